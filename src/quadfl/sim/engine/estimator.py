"""Estimator kernels: the IMU, the fix and the two filters of :mod:`quadfl.sim.plant.estimator`, compiled.

One vehicle per call, on its work block (``wk[C_EOFF:]``, offsets ``EW_*``) and its configuration
(``cfg[C_E:]``, offsets ``EC_*``), as every kernel: a single run and each lane of a batch call the
same code. :func:`estimate` is :meth:`quadfl.sim.plant.estimator.StateEstimator.update` (the sampling
schedule anchored at the first call, the IMU linear between samples, the fixes between two samples
fused at their own time, the held extrapolation between samples), :func:`ekf_propagate` and
:func:`ekf_correct` are :class:`~quadfl.sim.plant.estimator.ErrorStateEkf`'s, :func:`cf_correct` the
complementary filter's (its prediction is the EKF's nominal integrator with zero biases).

The sensors' standard normals come from tables in the work block, drawn in Python from the same
streams (``default_rng([seed, 2])`` for the IMU, 12 a sample, row 0 the turn-on biases;
``[seed, 3]`` for the fix, 6 a fix) in blocks of :data:`EST_BLOCK` rows: row j of a stream is
table row j mod rows, and a batch refills a lane's table block by block as it reads on
(:class:`quadfl.sim.plant.estimator.EstimatorStreams`).

The covariance products use the sparsity of the Jacobians (F P F^T block by block, the Joseph form
as P - K (H P) and its transpose, the 6 x 6 innovation solved by LU with partial pivoting), so the
estimate equals the Python filter's to rounding, not bit for bit (``tests/test_estimation.py``
bounds the difference).
"""

from __future__ import annotations

import math

from quadfl.sim.engine.compiling import kernel
from quadfl.sim.engine.layout import (
    C_E,
    C_EOFF,
    C_EST,
    EC_ALPHA,
    EC_AN,
    EC_BETA,
    EC_DT,
    EC_FIXROWS,
    EC_FIXSTEPS,
    EC_G,
    EC_GN,
    EC_IMUROWS,
    EC_IMUSTEPS,
    EC_KA,
    EC_NPEND,
    EC_PN,
    EC_QN,
    EC_RA,
    EC_RP,
    EC_SA,
    EC_SAW,
    EC_SG,
    EC_SGW,
    EC_WA,
    EC_WG,
    ECFG_SIZE,
    EST_EKF,
    EW_BA,
    EW_BG,
    EW_COV,
    EW_HAS,
    EW_JFIX,
    EW_JIMU,
    EW_K0,
    EW_KF,
    EW_KS,
    EW_LFIX,
    EW_NPEND,
    EW_NSAMP,
    EW_OUT,
    EW_P,
    EW_PEND,
    EW_Q,
    EW_SCR,
    EW_SMP,
    EW_TBA,
    EW_TBG,
    EW_V,
    EW_YAW,
    S_A,
    S_AD,
    S_P,
    S_Q,
    S_R,
    S_TRIG,
    S_V,
    S_W,
    STATE_SIZE,
)
from quadfl.sim.engine.readout import fill_trig, unwrap_near

# Scratch (offsets from EW_SCR): M (15 x 15), K (15 x 6), the LU of S (6 x 6), its pivots, temporaries.
_M, _K, _S, _PIV, _T = 0, 225, 315, 351, 357
# Temporaries (offsets from _T): the interpolated IMU (gyro0, gyro1, accel0, accel1), the new sample
# (gyro, accel), R0, the blocks A = F[v, theta], B = F[v, b_a], C = F[theta, theta], y, dx, a right-hand side.
_TM, _TNEW, _TR0, _TA, _TB, _TC, _TY, _TDX, _TX = 0, 12, 18, 42, 51, 60, 69, 75, 90
T_FB = 96
"""Where the caller puts the specific force f_B (3,) of a step for :func:`estimate` (offset from
EW_SCR + the temporaries' start, :data:`T_OFFSET`)."""
T_OFFSET = _T
_IDX = (0, 1, 2, 6, 7, 8)  # the error-state components a fix observes (position, attitude)


@kernel
def quat_mul(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a (x) b (estimation._quat_mul)."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@kernel
def quat_exp(tx, ty, tz):
    """Exp(theta), a rotation vector [rad] to a unit quaternion (estimation._quat_exp)."""
    angle = math.sqrt(tx * tx + ty * ty + tz * tz)
    if angle < 1e-6:
        c = 0.5 - angle * angle / 48.0
        return 1.0 - angle * angle / 8.0, tx * c, ty * c, tz * c
    c = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), tx * c, ty * c, tz * c


@kernel
def quat_log(w, x, y, z):
    """Log(q), the rotation vector [rad] of a unit quaternion, angle in [0, pi] (estimation._quat_log)."""
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-9:
        return 2.0 * x / w, 2.0 * y / w, 2.0 * z / w
    c = 2.0 * math.atan2(s, w) / s
    return x * c, y * c, z * c


@kernel
def normalized(w, x, y, z):
    """q / |q| with w >= 0 (estimation._normalized)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    if w < 0:
        return -w, -x, -y, -z
    return w, x, y, z


@kernel
def quat_rotation(w, x, y, z, out):
    """R{q} (body -> world, row-major) into out[0:9] (estimation._quat_rotation)."""
    out[0] = 1.0 - 2.0 * (y * y + z * z)
    out[1] = 2.0 * (x * y - w * z)
    out[2] = 2.0 * (x * z + w * y)
    out[3] = 2.0 * (x * y + w * z)
    out[4] = 1.0 - 2.0 * (x * x + z * z)
    out[5] = 2.0 * (y * z - w * x)
    out[6] = 2.0 * (x * z - w * y)
    out[7] = 2.0 * (y * z + w * x)
    out[8] = 1.0 - 2.0 * (x * x + y * y)


@kernel
def propagate_nominal(e, h, g, m, bg, ba, r0):
    """estimation.propagate_nominal on the block's p, v, q (in place) over h [s] with the IMU ``m``
    (gyro0, gyro1, accel0, accel1: 12) less the biases ``bg``, ``ba`` (3 each); R0 into ``r0`` (9),
    R1 into r0[9:18]. The mean corrected rate and force go to r0[18:24]."""
    w0x, w0y, w0z = m[0] - bg[0], m[1] - bg[1], m[2] - bg[2]
    w1x, w1y, w1z = m[3] - bg[0], m[4] - bg[1], m[5] - bg[2]
    f0x, f0y, f0z = m[6] - ba[0], m[7] - ba[1], m[8] - ba[2]
    f1x, f1y, f1z = m[9] - ba[0], m[10] - ba[1], m[11] - ba[2]
    hh = 0.5 * h
    h12 = h * h / 12.0
    tx = hh * (w0x + w1x) + h12 * (w0y * w1z - w0z * w1y)
    ty = hh * (w0y + w1y) + h12 * (w0z * w1x - w0x * w1z)
    tz = hh * (w0z + w1z) + h12 * (w0x * w1y - w0y * w1x)
    qw, qx, qy, qz = e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3]
    ew, ex, ey, ez = quat_exp(tx, ty, tz)
    aw, ax, ay, az = quat_mul(qw, qx, qy, qz, ew, ex, ey, ez)
    nw, nx, ny, nz = normalized(aw, ax, ay, az)
    quat_rotation(qw, qx, qy, qz, r0[0:9])
    quat_rotation(nw, nx, ny, nz, r0[9:18])
    a0x = r0[0] * f0x + r0[1] * f0y + r0[2] * f0z + 0.0
    a0y = r0[3] * f0x + r0[4] * f0y + r0[5] * f0z + 0.0
    a0z = r0[6] * f0x + r0[7] * f0y + r0[8] * f0z + -g
    a1x = r0[9] * f1x + r0[10] * f1y + r0[11] * f1z + 0.0
    a1y = r0[12] * f1x + r0[13] * f1y + r0[14] * f1z + 0.0
    a1z = r0[15] * f1x + r0[16] * f1y + r0[17] * f1z + -g
    h6 = h * h / 6.0
    px, py, pz = e[EW_P], e[EW_P + 1], e[EW_P + 2]
    vx, vy, vz = e[EW_V], e[EW_V + 1], e[EW_V + 2]
    e[EW_V], e[EW_V + 1], e[EW_V + 2] = vx + hh * (a0x + a1x), vy + hh * (a0y + a1y), vz + hh * (a0z + a1z)
    e[EW_P] = px + h * vx + h6 * (2.0 * a0x + a1x)
    e[EW_P + 1] = py + h * vy + h6 * (2.0 * a0y + a1y)
    e[EW_P + 2] = pz + h * vz + h6 * (2.0 * a0z + a1z)
    e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3] = nw, nx, ny, nz
    r0[18], r0[19], r0[20] = 0.5 * (w0x + w1x), 0.5 * (w0y + w1y), 0.5 * (w0z + w1z)
    r0[21], r0[22], r0[23] = 0.5 * (f0x + f1x), 0.5 * (f0y + f1y), 0.5 * (f0z + f1z)


@kernel
def _symmetrize(P):
    for a in range(15):
        for b in range(a + 1, 15):
            v = 0.5 * (P[15 * a + b] + P[15 * b + a])
            P[15 * a + b] = v
            P[15 * b + a] = v


@kernel
def ekf_propagate(c, e, h, m):
    """ErrorStateEkf.propagate over h [s] with the raw IMU ``m`` (gyro0, gyro1, accel0, accel1):
    the nominal state, then P <- F P F^T + Q, F's blocks A = -R0 [f]_x h, B = -R0 h, C = R{omega h}^T,
    h I and -h I (Sola 2017, sec. 5.4.3), block by block."""
    scr = e[EW_SCR:]
    t = scr[_T:]
    r0 = t[_TR0 : _TR0 + 24]  # R0 (9), R1 (9), mean omega (3), mean f (3)
    propagate_nominal(e, h, c[EC_G], m, e[EW_BG : EW_BG + 3], e[EW_BA : EW_BA + 3], r0)
    wmx, wmy, wmz = r0[18] * h, r0[19] * h, r0[20] * h
    fx, fy, fz = r0[21], r0[22], r0[23]
    A = t[_TA : _TA + 9]
    B = t[_TB : _TB + 9]
    C = t[_TC : _TC + 9]
    for i in range(3):
        ri0, ri1, ri2 = -r0[3 * i], -r0[3 * i + 1], -r0[3 * i + 2]
        # (-R0 [f]_x)[i, :] * h, [f]_x = [[0, -fz, fy], [fz, 0, -fx], [-fy, fx, 0]]
        A[3 * i] = (ri1 * fz + ri2 * -fy) * h
        A[3 * i + 1] = (ri0 * -fz + ri2 * fx) * h
        A[3 * i + 2] = (ri0 * fy + ri1 * -fx) * h
        B[3 * i], B[3 * i + 1], B[3 * i + 2] = ri0 * h, ri1 * h, ri2 * h
    qw, qx, qy, qz = quat_exp(wmx, wmy, wmz)
    quat_rotation(qw, qx, qy, qz, r0[0:9])  # R{omega h}, transposed below (r0 is free now)
    for i in range(3):
        for j in range(3):
            C[3 * i + j] = r0[3 * j + i]
    P = e[EW_COV : EW_COV + 225]
    M = scr[_M : _M + 225]
    for b in range(15):
        for i in range(3):
            M[15 * i + b] = P[15 * i + b] + h * P[15 * (3 + i) + b]
            M[15 * (3 + i) + b] = (
                P[15 * (3 + i) + b]
                + (A[3 * i] * P[90 + b] + A[3 * i + 1] * P[105 + b] + A[3 * i + 2] * P[120 + b])
                + (B[3 * i] * P[135 + b] + B[3 * i + 1] * P[150 + b] + B[3 * i + 2] * P[165 + b])
            )
            M[15 * (6 + i) + b] = (
                C[3 * i] * P[90 + b] + C[3 * i + 1] * P[105 + b] + C[3 * i + 2] * P[120 + b]
            ) - h * P[15 * (12 + i) + b]
        for i in range(9, 15):
            M[15 * i + b] = P[15 * i + b]
    for a in range(15):
        r = 15 * a
        for j in range(3):
            P[r + j] = M[r + j] + h * M[r + 3 + j]
            P[r + 3 + j] = (
                M[r + 3 + j]
                + (M[r + 6] * A[3 * j] + M[r + 7] * A[3 * j + 1] + M[r + 8] * A[3 * j + 2])
                + (M[r + 9] * B[3 * j] + M[r + 10] * B[3 * j + 1] + M[r + 11] * B[3 * j + 2])
            )
            P[r + 6 + j] = (M[r + 6] * C[3 * j] + M[r + 7] * C[3 * j + 1] + M[r + 8] * C[3 * j + 2]) - h * M[r + 12 + j]
        for j in range(9, 15):
            P[r + j] = M[r + j]
    qa, qg = (c[EC_SA] * h) * (c[EC_SA] * h), (c[EC_SG] * h) * (c[EC_SG] * h)
    qaw, qgw = c[EC_SAW] * c[EC_SAW] * h, c[EC_SGW] * c[EC_SGW] * h
    for i in range(3):
        P[16 * (3 + i)] += qa
        P[16 * (6 + i)] += qg
        P[16 * (9 + i)] += qaw
        P[16 * (12 + i)] += qgw
    _symmetrize(P)


@kernel
def ekf_correct(c, e, fix):
    """ErrorStateEkf.correct with the fix ``fix`` (p (3), q (4)): K = P H^T S^-1 (S = H P H^T + V by LU
    with partial pivoting), the Joseph form (I - K H) P (I - K H)^T + K V K^T, injection and reset
    P <- G P G^T (Sola 2017, sec. 6)."""
    scr = e[EW_SCR:]
    t = scr[_T:]
    P = e[EW_COV : EW_COV + 225]
    M = scr[_M : _M + 225]
    K = scr[_K : _K + 90]
    S = scr[_S : _S + 36]
    piv = scr[_PIV : _PIV + 6]
    y = t[_TY : _TY + 6]
    dx = t[_TDX : _TDX + 15]
    x = t[_TX : _TX + 6]
    qw, qx, qy, qz = e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3]
    ew, ex, ey, ez = quat_mul(qw, -qx, -qy, -qz, fix[3], fix[4], fix[5], fix[6])
    y[3], y[4], y[5] = quat_log(ew, ex, ey, ez)
    for i in range(3):
        y[i] = fix[i] - e[EW_P + i]
    for i in range(6):
        for j in range(6):
            S[6 * i + j] = P[15 * _IDX[i] + _IDX[j]]
        S[7 * i] += c[EC_RP] if i < 3 else c[EC_RA]
    for col in range(6):  # LU with partial pivoting (LAPACK's gesv)
        p = col
        for r in range(col + 1, 6):
            if abs(S[6 * r + col]) > abs(S[6 * p + col]):
                p = r
        piv[col] = p
        if p != col:
            for j in range(6):
                S[6 * col + j], S[6 * p + j] = S[6 * p + j], S[6 * col + j]
        d = S[7 * col]
        for r in range(col + 1, 6):
            lr = S[6 * r + col] / d
            S[6 * r + col] = lr
            for j in range(col + 1, 6):
                S[6 * r + j] -= lr * S[6 * col + j]
    for a in range(15):  # K[a, :] = S^-1 (P H^T)[a, :]^T (S symmetric)
        for j in range(6):
            x[j] = P[15 * a + _IDX[j]]
        for col in range(6):
            p = int(piv[col])
            if p != col:
                x[col], x[p] = x[p], x[col]
        for i in range(6):
            acc = x[i]
            for j in range(i):
                acc -= S[6 * i + j] * x[j]
            x[i] = acc
        for i in range(5, -1, -1):
            acc = x[i]
            for j in range(i + 1, 6):
                acc -= S[6 * i + j] * x[j]
            x[i] = acc / S[7 * i]
        for j in range(6):
            K[6 * a + j] = x[j]
    for a in range(15):
        acc = 0.0
        for j in range(6):
            acc += K[6 * a + j] * y[j]
        dx[a] = acc
    for a in range(15):  # M = (I - K H) P = P - K (H P)
        for b in range(15):
            acc = P[15 * a + b]
            for j in range(6):
                acc -= K[6 * a + j] * P[15 * _IDX[j] + b]
            M[15 * a + b] = acc
    for a in range(15):  # P = M (I - K H)^T + K V K^T
        for b in range(15):
            acc = M[15 * a + b]
            for j in range(6):
                acc -= M[15 * a + _IDX[j]] * K[6 * b + j]
            kv = 0.0
            for j in range(6):
                kv += K[6 * a + j] * (c[EC_RP] if j < 3 else c[EC_RA]) * K[6 * b + j]
            P[15 * a + b] = acc + kv
    for i in range(3):
        e[EW_P + i] += dx[i]
        e[EW_V + i] += dx[3 + i]
        e[EW_BA + i] += dx[9 + i]
        e[EW_BG + i] += dx[12 + i]
    ew, ex, ey, ez = quat_exp(dx[6], dx[7], dx[8])
    aw, ax, ay, az = quat_mul(qw, qx, qy, qz, ew, ex, ey, ez)
    e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3] = normalized(aw, ax, ay, az)
    # Reset: G = diag(I, I, I - [d theta / 2]_x, I, I); P <- G P G^T.
    hx, hy, hz = 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8]
    G = t[_TC : _TC + 9]
    G[0], G[1], G[2] = 1.0, hz, -hy
    G[3], G[4], G[5] = -hz, 1.0, hx
    G[6], G[7], G[8] = hy, -hx, 1.0
    for b in range(15):
        for a in range(15):
            M[15 * a + b] = P[15 * a + b]
        for i in range(3):
            M[15 * (6 + i) + b] = G[3 * i] * P[90 + b] + G[3 * i + 1] * P[105 + b] + G[3 * i + 2] * P[120 + b]
    for a in range(15):
        r = 15 * a
        for b in range(15):
            P[r + b] = M[r + b]
        for j in range(3):
            P[r + 6 + j] = M[r + 6] * G[3 * j] + M[r + 7] * G[3 * j + 1] + M[r + 8] * G[3 * j + 2]
    _symmetrize(P)


@kernel
def cf_correct(c, e, fix):
    """ComplementaryFilter.correct: q <- q (x) Exp(k_a Log(q^* (x) q_fix)), p += alpha e, v += (beta / T) e."""
    qw, qx, qy, qz = e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3]
    ew, ex, ey, ez = quat_mul(qw, -qx, -qy, -qz, fix[3], fix[4], fix[5], fix[6])
    tx, ty, tz = quat_log(ew, ex, ey, ez)
    ka = c[EC_KA]
    ew, ex, ey, ez = quat_exp(ka * tx, ka * ty, ka * tz)
    aw, ax, ay, az = quat_mul(qw, qx, qy, qz, ew, ex, ey, ez)
    e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3] = normalized(aw, ax, ay, az)
    for i in range(3):
        d = fix[i] - e[EW_P + i]
        e[EW_P + i] = e[EW_P + i] + c[EC_ALPHA] * d
        e[EW_V + i] = e[EW_V + i] + c[EC_BETA] * d


@kernel
def _propagate(kind, c, e, h, m):
    if kind == EST_EKF:
        ekf_propagate(c, e, h, m)
    else:  # the complementary filter: the raw IMU (no bias estimate), the same integrator
        t = e[EW_SCR + _T :]
        propagate_nominal(e, h, c[EC_G], m, e[EW_BG : EW_BG + 3], e[EW_BA : EW_BA + 3], t[_TR0 : _TR0 + 24])


@kernel
def _correct(kind, c, e, fix):
    if kind == EST_EKF:
        ekf_correct(c, e, fix)
    else:
        cf_correct(c, e, fix)


@kernel
def _measured_at(e, j, k, kp, new, m):
    """The IMU at step j, linear between the previous sample (step kp) and the new one (step k),
    into m[0:3] (gyro) and m[6:9] (accel); callers pass the view (``m[3:]`` for the second
    sample), not an offset (a constant offset would be typed as that literal and compile one
    specialization per number)."""
    s = (j - kp) / (k - kp)
    for i in range(3):
        gp, ap = e[EW_SMP + i], e[EW_SMP + 3 + i]
        m[i] = gp + s * (new[i] - gp)
        m[6 + i] = ap + s * (new[3 + i] - ap)


@kernel
def estimate(k, s, fb, cfg, wk):
    """StateEstimator.update at step k from the true state ``s`` and the specific force ``fb`` (3,)
    [m/s^2], body frame; the estimate (a state, STATE_SIZE) into the block's EW_OUT. Returns the
    estimate's offset in ``wk``."""
    eo = int(cfg[C_EOFF])
    e = wk[eo:]
    c = cfg[C_E : C_E + ECFG_SIZE]
    kind = int(cfg[C_EST])
    t = e[EW_SCR + _T :]
    if e[EW_K0] < 0:
        e[EW_K0], e[EW_KF], e[EW_KS] = k, k, k
    phase = k - int(e[EW_K0])
    dt = c[EC_DT]
    imu_base = EW_PEND + 8 * int(c[EC_NPEND]) if c[EC_NPEND] > 0 else EW_PEND
    fix_base = imu_base + 12 * int(c[EC_IMUROWS])
    if phase % int(c[EC_IMUSTEPS]) == 0:
        j = int(e[EW_JIMU])
        e[EW_JIMU] = j + 1
        row = imu_base + 12 * (j % int(c[EC_IMUROWS]))
        if e[EW_NSAMP] > 0:
            for i in range(3):
                e[EW_TBG + i] = e[EW_TBG + i] + c[EC_WG] * e[row + 6 + i]
                e[EW_TBA + i] = e[EW_TBA + i] + c[EC_WA] * e[row + 9 + i]
        e[EW_NSAMP] += 1
        new = t[_TNEW : _TNEW + 6]
        for i in range(3):
            new[i] = s[S_W + i] + e[EW_TBG + i] + c[EC_GN] * e[row + i]
            new[3 + i] = fb[i] + e[EW_TBA + i] + c[EC_AN] * e[row + 3 + i]
        kf = int(e[EW_KF])
        m = t[_TM : _TM + 12]
        if e[EW_HAS] != 0.0 and k > kf:
            kp = int(e[EW_KS])
            for pi in range(int(e[EW_NPEND])):
                pend = e[EW_PEND + 8 * pi : EW_PEND + 8 * pi + 8]
                kfix = int(pend[0])
                _measured_at(e, kf, k, kp, new, m)
                _measured_at(e, kfix, k, kp, new, m[3:])
                _propagate(kind, c, e, (kfix - kf) * dt, m)
                _correct(kind, c, e, pend[1:8])
                kf = kfix
            _measured_at(e, kf, k, kp, new, m)
            for i in range(3):
                m[3 + i] = new[i]
                m[9 + i] = new[3 + i]
            _propagate(kind, c, e, (k - kf) * dt, m)
        e[EW_NPEND] = 0
        for i in range(6):
            e[EW_SMP + i] = new[i]
        e[EW_KS], e[EW_KF], e[EW_HAS] = k, k, 1.0
    if phase % int(c[EC_FIXSTEPS]) == 0:
        j = int(e[EW_JFIX])
        e[EW_JFIX] = j + 1
        row = fix_base + 6 * (j % int(c[EC_FIXROWS]))
        fix = e[EW_LFIX : EW_LFIX + 7]
        pn, qn = c[EC_PN], c[EC_QN]
        for i in range(3):
            fix[i] = s[S_P + i] + pn * e[row + i]
        ew, ex, ey, ez = quat_exp(qn * e[row + 3], qn * e[row + 4], qn * e[row + 5])
        aw, ax, ay, az = quat_mul(s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3], ew, ex, ey, ez)
        fix[3], fix[4], fix[5], fix[6] = normalized(aw, ax, ay, az)
        if k == int(e[EW_KF]):
            _correct(kind, c, e, fix)
        else:  # fused when the next IMU sample brackets it
            pi = int(e[EW_NPEND])
            e[EW_NPEND] = pi + 1
            o = EW_PEND + 8 * pi
            e[o] = k
            for i in range(7):
                e[o + 1 + i] = fix[i]
    estimate_out(k, c, e)
    return eo + EW_OUT


@kernel
def estimate_out(k, c, e):
    """StateEstimator._estimate: the filter's state at step k, or between IMU samples its
    extrapolation with the last sample held, as a state (position, velocity, Euler angles with the
    yaw unwrapped, alpha', R{q}, q, omega_B, the trigonometry) at the block's EW_OUT."""
    out = e[EW_OUT : EW_OUT + STATE_SIZE]
    px, py, pz = e[EW_P], e[EW_P + 1], e[EW_P + 2]
    vx, vy, vz = e[EW_V], e[EW_V + 1], e[EW_V + 2]
    qw, qx, qy, qz = e[EW_Q], e[EW_Q + 1], e[EW_Q + 2], e[EW_Q + 3]
    has = e[EW_HAS] != 0.0
    wx = wy = wz = 0.0
    if has:
        wx, wy, wz = e[EW_SMP] - e[EW_BG], e[EW_SMP + 1] - e[EW_BG + 1], e[EW_SMP + 2] - e[EW_BG + 2]
    kf = int(e[EW_KF])
    if k > kf and has:
        tau = (k - kf) * c[EC_DT]
        r = out[S_R : S_R + 9]
        quat_rotation(qw, qx, qy, qz, r)
        fx, fy, fz = e[EW_SMP + 3] - e[EW_BA], e[EW_SMP + 4] - e[EW_BA + 1], e[EW_SMP + 5] - e[EW_BA + 2]
        ax = r[0] * fx + r[1] * fy + r[2] * fz - 0.0
        ay = r[3] * fx + r[4] * fy + r[5] * fz - 0.0
        az = r[6] * fx + r[7] * fy + r[8] * fz - c[EC_G]
        h2 = 0.5 * tau * tau
        px, py, pz = px + vx * tau + h2 * ax, py + vy * tau + h2 * ay, pz + vz * tau + h2 * az
        vx, vy, vz = vx + ax * tau, vy + ay * tau, vz + az * tau
        ew, ex, ey, ez = quat_exp(wx * tau, wy * tau, wz * tau)
        aw, bx, by, bz = quat_mul(qw, qx, qy, qz, ew, ex, ey, ez)
        qw, qx, qy, qz = normalized(aw, bx, by, bz)
    out[S_P], out[S_P + 1], out[S_P + 2] = px, py, pz
    out[S_V], out[S_V + 1], out[S_V + 2] = vx, vy, vz
    quat_rotation(qw, qx, qy, qz, out[S_R : S_R + 9])
    r02 = out[S_R + 2]
    r02 = min(1.0, max(-1.0, r02))
    phi = math.atan2(-out[S_R + 5], out[S_R + 8])
    theta = math.asin(r02)
    psi = unwrap_near(math.atan2(-out[S_R + 1], out[S_R]), e[EW_YAW])
    e[EW_YAW] = psi
    out[S_A], out[S_A + 1], out[S_A + 2] = phi, theta, psi
    fill_trig(out)
    sp, cp, st, ct = out[S_TRIG + 4], out[S_TRIG + 5], out[S_TRIG + 2], out[S_TRIG + 3]
    dphi = (cp * wx - sp * wy) / ct
    out[S_AD], out[S_AD + 1], out[S_AD + 2] = dphi, sp * wx + cp * wy, wz - st * dphi
    out[S_Q], out[S_Q + 1], out[S_Q + 2], out[S_Q + 3] = qw, qx, qy, qz
    out[S_W], out[S_W + 1], out[S_W + 2] = wx, wy, wz
