"""The kernels' array layouts: offsets into the plain float64 arrays every kernel works on.

Shared by every kernel module (:mod:`quadfl.sim.engine.kernels` lists them) and by the Python that packs
and unpacks the arrays (:mod:`quadfl.sim.engine`, :mod:`quadfl.sim.run.batch`). Constants only.

* vehicle ``veh`` (:data:`VEH_SIZE`): m [kg], g [m/s^2], I (3 x 3, row-major) [kg m^2], I^-1,
  ``inertia_diagonal`` (1.0 or 0.0), B (4 x 4, eq. 1: rotor forces -> (u, tau)), B^-1, the COM offset
  c_B (3,) [m] from the MJCF body origin (body frame), m g [N], and rotor limits lo (4,), hi (4,) [N];
  see :func:`quadfl.sim.engine.vehicle_vector`.
* state ``s`` (:data:`STATE_SIZE`): p (3) [m], p' (3) [m/s], alpha (3) [rad], alpha' (3) [rad/s],
  R_WB (9, row-major), quaternion (w, x, y, z), omega_B (3) [rad/s], then the trigonometry of alpha:
  sin phi, cos phi, sin theta, cos theta, sin psi, cos psi (:func:`quadfl.sim.engine.readout.fill_trig`;
  the laws and the batch metrics take it from here, so that each is computed once per state: the same
  values, bit for bit, as ``math.sin``/``math.cos`` of the angles where they are used).
* reference row ``r`` (:data:`REF_SIZE`): p_r and its derivatives 1..4 (5 x 3), then psi_r, psi_r', psi_r''.
* gains ``gn`` (:data:`GAINS_SIZE`): K_1..K_4 diagonals (4 x 3, row k = K_(k+1)), then k_psi1, k_psi2.
* law output ``out`` (:data:`OUT_SIZE`): rotor forces f_1..f_4 [N], tau_B (3) [N m], v_u [N/s^2].
* baseline gains ``lg`` (:data:`LGAINS_SIZE`): SE(3) k_x, k_v, k_R, k_W (4 x 3); PID k_d, k_p, k_i,
  k_R, k_W (5 x 3) and the integral limit; see :func:`quadfl.sim.engine.law_gains_vector`.
* run configuration ``cfg`` (:data:`CFG_SIZE`, ``C_*``), per-run work ``wk`` (:data:`WORK_SIZE`, ``W_*``),
  log row (:data:`NCOL`, ``L_*``), a step's exit codes, MuJoCo's warning numbers, and the batch
  metrics' accumulator (:data:`ACC_SIZE`, ``A_*``).
"""

from __future__ import annotations

import math

# ---- layouts ------------------------------------------------------------------------------------

V_M, V_G, V_I, V_IINV, V_DIAG, V_B, V_BINV, V_COM, V_HOVER, V_LO, V_HI = 0, 1, 2, 11, 20, 21, 37, 53, 56, 57, 61
VEH_SIZE = 65

S_P, S_V, S_A, S_AD, S_R, S_Q, S_W, S_TRIG = 0, 3, 6, 9, 12, 21, 25, 28
STATE_SIZE = 34

R_YAW = 15
REF_SIZE = 18

G_KPSI = 12
GAINS_SIZE = 14

O_F, O_TAU, O_VU = 0, 4, 7
OUT_SIZE = 8


LGAINS_SIZE = 16


# ---- the closed loop, one vehicle per call ------------------------------------------------------
#
# Run configuration ``cfg`` (float64, CFG_SIZE): scalars, then the gains, the controller's vehicle
# (its nominal model), the plant's vehicle (COM offset of the read-out, rotor limits, and the
# analytic plant's model) and a baseline's gains (C_LAW selects the law). Mutable per-run work
# ``wk`` (float64, WORK_SIZE); W_INT holds the PID's integral, W_WHY which singular case ended a run.

C_DT, C_CDT, C_EVERY, C_LAW, C_LIM, C_NOISE, C_WIND, C_LAG, C_COM, C_WARN = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
C_NSTD, C_WVEL, C_DRAG, C_GA, C_GB, C_GSIG, C_LOST, C_CHECKCMD, C_TAU = 10, 14, 17, 18, 19, 20, 21, 22, 23
C_GAINS = 24
C_VEH = C_GAINS + GAINS_SIZE
C_PVEH = C_VEH + VEH_SIZE
C_LGAINS = C_PVEH + VEH_SIZE
# Rotor speeds (the MuJoCo plant of quadfl.sim.plant.mujoco_effects): C_SPEED 1.0 maps the clipped
# force to the commanded speed sqrt(f / k_eta) (C_KETA), after clipping it to the rotors' thrust range
# [C_FMIN, C_FMAX]; the applied forces are then k_eta act^2 and the rotor speeds act go to L_OMEGA.
C_SPEED = C_LGAINS + LGAINS_SIZE
C_KETA, C_FMIN, C_FMAX = C_SPEED + 1, C_SPEED + 2, C_SPEED + 3
# The analytic plant's effects (quadfl.sim.plant.AnalyticPlant with effects; read where C_SPEED):
# k_m [N m s^2/rad^2], the reaction-torque signs s_1..4, the hubs r_1..4 from the COM (4 x 3, body
# frame) [m], aerodynamics on (1.0) and c_Dx, c_Dy, c_Dz, k_d, k_z, k_flap, k_h (RotorPy's keys),
# ground effect on (1.0) and rotor radius [m], floor height [m], min height ratio, and tau_m [s].
C_KM = C_SPEED + 4
C_YAWS = C_KM + 1
C_HUBS = C_YAWS + 4
C_AERO_ON = C_HUBS + 12
C_AERO = C_AERO_ON + 1
C_GROUND_ON = C_AERO + 7
C_GROUND = C_GROUND_ON + 1
C_TAUM = C_GROUND + 3
# Latency: the law reads the state of C_DELAY steps ago, from a ring buffer of
# min(C_DELAY, n) + 1 states (STATE_SIZE each) in the work vector after WORK_SIZE (delay_rows).
C_DELAY = C_TAUM + 1
# A state estimator (quadfl.sim.plant.estimator, compiled in quadfl.sim.engine.estimator): C_EST 0 none,
# EST_EKF or EST_CF; its block of the work vector starts at wk[C_EOFF] (after the latency's ring), and
# its configuration is cfg[C_E:C_E + ECFG_SIZE] (EC_* offsets from C_E).
C_EST = C_DELAY + 1
C_EOFF = C_EST + 1
C_E = C_EOFF + 1
# Estimator configuration (offsets from C_E): physics steps per IMU sample and per fix, dt [s], g
# [m/s^2]; the IMU's noise std (gyro, accel), its bias walks per sample (walk sqrt(T)); the fix's
# position and attitude noise std; the EKF's assumed noise (gyro, accel per sample, gyro and accel
# walk per sqrt(s)) and its fix variances (position, attitude); the complementary filter's k_a,
# alpha and beta / T_fix; the rows of the IMU and fix stream tables, the pending-fix capacity; the
# specific force's source (ESF_*); and 1.0 where the stream tables are refilled block by block.
(EC_IMUSTEPS, EC_FIXSTEPS, EC_DT, EC_G, EC_GN, EC_AN, EC_WG, EC_WA, EC_PN, EC_QN) = range(10)
(EC_SG, EC_SA, EC_SGW, EC_SAW, EC_RP, EC_RA, EC_KA, EC_ALPHA, EC_BETA) = range(10, 19)
(EC_IMUROWS, EC_FIXROWS, EC_NPEND, EC_SF, EC_REFILL) = range(19, 24)
ECFG_SIZE = 24
CFG_SIZE = C_E + ECFG_SIZE
EST_NONE, EST_EKF, EST_CF = 0, 1, 2
ESF_FORCES, ESF_LAG, ESF_SPEEDS = 0, 1, 2  # the specific force from W_FAPP, from act (rotor lag), from rotor speeds
# The estimator's work block (offsets from wk[C_EOFF]): the first step k0 (-1 before it), the filter's
# step, the last IMU sample's step, whether there is one, the next row of the IMU and the fix streams,
# pending fixes, IMU samples taken, the estimate's yaw; the last raw sample (gyro, accel), the IMU's
# true biases (gyro, accel), the nominal state p, v, q, a_b, w_b, the latest fix (p, q), the estimate
# (a state, STATE_SIZE), the covariance (15 x 15), scratch, the pending fixes (k, p, q: 8 each), then
# the IMU stream table (rows x 12) and the fix stream table (rows x 6).
EW_K0, EW_KF, EW_KS, EW_HAS, EW_JIMU, EW_JFIX, EW_NPEND, EW_NSAMP, EW_YAW = range(9)
EW_SMP, EW_TBG, EW_TBA = 9, 15, 18
EW_P, EW_V, EW_Q, EW_BA, EW_BG = 21, 24, 27, 31, 34
EW_LFIX = 37
EW_OUT = 44
EW_COV = EW_OUT + 34
EW_SCR = EW_COV + 225
EW_SCR_SIZE = 225 + 90 + 36 + 6 + 99
EW_PEND = EW_SCR + EW_SCR_SIZE
EST_BLOCK = 256  # rows per block of a stream table (quadfl.sim.plant.estimator draws 256 samples at a time)

LAW_PAPER, LAW_SMALL_ANGLE, LAW_SE3, LAW_PID = 0, 1, 2, 3

W_EXT, W_YAW, W_GUST, W_OUT, W_LU, W_LUD, W_MEAS = 0, 2, 3, 6, 14, 15, 16
W_TRUE = W_MEAS + STATE_SIZE
W_INT = W_TRUE + STATE_SIZE
W_SAT, W_FAPP, W_FW, W_T, W_ERR, W_STOP, W_WHY, W_X = (
    W_INT + 3,
    W_INT + 4,
    W_INT + 8,
    W_INT + 11,
    W_INT + 12,
    W_INT + 13,
    W_INT + 14,
    W_INT + 16,
)
W_AIR = W_X + 16  # the wind velocity of step k (3,) [m/s], world frame: what the air-velocity callback reads
WORK_SIZE = W_AIR + 3
W_RING = WORK_SIZE  # the latency's ring buffer of states, when C_DELAY > 0 (the work vector is longer)

# Log row columns (NCOL): the schema of quadfl.log.LOG_ARRAYS, then applied forces and saturation,
# then the rotor speeds.
L_T, L_P, L_V, L_A, L_AD, L_U, L_UD, L_TAU, L_F, L_RP, L_RYAW, L_APP, L_SAT = (
    0,
    1,
    4,
    7,
    10,
    13,
    14,
    15,
    18,
    22,
    25,
    26,
    30,
)
L_OMEGA = 31  # rotor speeds omega_1..4 [rad/s] (a plant with rotor speeds, C_SPEED; NaN otherwise)
NCOL = 35
L_EST = NCOL  # a run with an estimator logs NCOL_EST columns: its estimate p, p', alpha, alpha' after NCOL
NCOL_EST = NCOL + 12

# Exit codes of a step.
OK, SINGULAR, BAD_QACC, NONFINITE_STATE, BAD_CTRL, NONFINITE_CMD, LOST_TRACK, BAD_QPOS = 0, 1, 2, 3, 4, 5, 6, 7


WARN_BADQPOS, WARN_BADQVEL, WARN_BADQACC, WARN_BADCTRL = 3, 4, 5, 6  # mujoco.mjtWarning values (tests check them)


A_SUMSQ, A_MAXERR, A_FINALERR, A_FINALYAW, A_FMAX, A_FMIN, A_AMAX, A_AMIN, A_SAT, A_MINCOS, A_FINALT = range(11)
ACC_SIZE = 11

TWO_PI = 2.0 * math.pi
