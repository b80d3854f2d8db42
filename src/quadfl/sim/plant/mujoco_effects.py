"""Rotor speeds and rotor aerodynamics inside MuJoCo: actuator filters and a passive-force callback.

:func:`add_effects` turns every actuator of a vehicle's MjSpec into a first-order filter with the motor
time constant (``dyntype="filter"``, ``dynprm[0] = tau_m``): the actuator state ``act_i`` is the rotor
speed omega_i [rad/s] and ``ctrl_i`` the commanded speed omega_cmd,i [rad/s], so MuJoCo's RK4 integrates
omega' = (omega_cmd - omega) / tau_m together with the body. The actuators' own force is switched off
(gain 0, bias 0); a passive-force callback (``mjcb_passive``) applies instead, in every RK4 stage, the
wrench of :func:`quadfl.model.rotor.body_wrench_B`: thrust k_eta omega^2 (times the ground-effect gain,
plus translational lift), reaction torques s_i k_m omega^2, the H-force, flapping and parasitic drag,
with the air velocity relative to the wind held in ``mjData.userdata``.

Callbacks are global to the process (every model, every thread of a ``mujoco.batch.Batch``), so the
callback reads everything from the model and the data it is given: its coefficients are a custom
numeric :data:`NUMERIC_NAME` (one row per simulation of a batch, ``b.numeric(NUMERIC_NAME).data``), the
wind is 3 ``userdata`` slots. A model without that numeric is left untouched. The numeric is found as
the first one of size :data:`LAYOUT_SIZE` whose slot 0 is :data:`MAGIC` (the same rule in Python and in
the compiled callback).

Coefficient layout (float64, :func:`effects_vector`; ``SLOT_*`` constants name the slots):

=====  ==================  =====================================================================
slot   name                meaning
=====  ==================  =====================================================================
0      ``MAGIC``           :data:`MAGIC`, layout tag and version (layout 1)
1      ``BODY``            body id of the free body; -1 until :func:`finish_effects`
2      ``DOF``             dof address of its free joint (``jnt_dofadr``); -1 until finished
3      ``ACT``             ``act`` address of rotor 1's speed (rotors 1..4 contiguous)
4      ``WIND``            ``userdata`` address of the wind velocity wind_W (3 slots) [m/s]
5      ``K_ETA``           k_eta, thrust coefficient [N/(rad/s)^2]
6      ``K_M``             k_m, reaction torque coefficient [N m/(rad/s)^2]
7      ``TAU_M``           tau_m [s] (informational: MuJoCo integrates ``actuator_dynprm[:, 0]``)
8-9    ``SPEED_MIN/MAX``   rotor_speed_min, rotor_speed_max [rad/s] (informational, not applied)
10-13  ``YAW``             s_i, sign of each rotor's reaction torque about body z
14-25  ``ROTOR_POS``       p_i (4 x 3, row-major), hub positions from the BODY ORIGIN in B [m]
26-28  ``COM``             com_B, the COM from the body origin in B [m]
29     ``AERO_ON``         1: aerodynamic terms on, 0: off (``aero=None``)
30-36  ``AERO``            c_Dx, c_Dy, c_Dz [kg/m], k_d, k_z [kg/rad], k_flap [kg m/rad], k_h [kg/m]
37     ``GROUND_ON``       1: ground effect on, 0: off
38-40  ``GROUND``          rotor_radius [m], floor_height (world z) [m], min_height_ratio [-]
=====  ==================  =====================================================================

The wrench (gravity excluded) is evaluated at the state MuJoCo hands the callback: R = ``xmat[body]``
(body to world), x = ``xpos[body]``, v = ``qvel[dof:dof+3]`` (world velocity of the body origin),
omega_B = ``qvel[dof+3:dof+6]``, omega_i = ``act[ACT+i]``. Then v_COM_W = v + R (omega_B x com_B),
v_air_B = R^T (v_COM_W - wind_W), r_i = p_i - com_B (from the COM), the hub heights are
x_z + (R p_i)_z, and (F_B, M_B about the COM) = ``body_wrench_B``. For the free joint the
generalized force of a force F_W = R F_B and moment M_W = R M_B at the COM is (F_W, M_B + com_B x F_B):
its linear dofs are world-frame and its angular dofs body-frame about the body origin
(``tests/test_mujoco_effects.py`` checks this against ``mujoco.mj_applyFT``). It is ADDED to
``qfrc_passive``. MuJoCo calls ``mjcb_passive`` at the end of ``mj_passive``, which it skips when
springs and dampers are both disabled (``mjDSBL_SPRING | mjDSBL_DAMPER``, measured with mujoco 4.1):
:func:`finish_effects` refuses such a model.

Per simulation of a ``mujoco.batch.Batch`` (mujoco 4.1): ``b.numeric(NUMERIC_NAME).data = rows``
(nsim x LAYOUT_SIZE, whole rows: its rows are read-only views), or in place through
``b.expand("numeric_data")[:, adr + slot]`` with ``adr = model.numeric(NUMERIC_NAME).adr``; the wind is
``b.userdata[:, wind_slice(model)]``.

:func:`python_passive` is the reference implementation (numpy, through ``body_wrench_B``); the compiled
callback (a numba ``cfunc``, ``cache=True``, fastmath off) writes the same floating-point operations in
scalar form and reads the struct fields from raw pointers, at byte offsets found at import by scanning
the ``mjModel`` / ``mjData`` structs for known array addresses (:func:`discover_offsets`). It is
installed once per process (:func:`install_callback`, when the first model with the effects is
built) and stays: models without the numeric pass through it. Where the offsets are not found, a
plant with rotor speeds is refused in one line (:func:`unavailable_message`), not flown by the
Python callback (80-100x slower, and refused by a ``mujoco.batch.Batch``, whose physics callbacks
must be C functions).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import mujoco
import numba
import numpy as np
import numpy.typing as npt
from numba import types
from numba.extending import intrinsic

from quadfl.errors import VehicleError
from quadfl.model.params import QuadParams
from quadfl.model.rotor import (
    AeroModel,
    GroundEffect,
    RotorModel,
    body_wrench_B,
    commanded_rotor_speeds,
    ground_effect_gain,
)

__all__ = [
    "NUMERIC_NAME",
    "BODY_TEXT_NAME",
    "MAGIC",
    "LAYOUT_SIZE",
    "effects_vector",
    "add_effects",
    "finish_effects",
    "find_effects",
    "wind_slice",
    "set_wind",
    "python_passive",
    "effects_callback",
    "install_callback",
    "unavailable_message",
    "StructOffsets",
    "discover_offsets",
    "OFFSETS",
    "OFFSETS_ERROR",
]

FloatArray = npt.NDArray[np.float64]

NUMERIC_NAME = "quadfl_effects"
"""Name of the custom numeric that holds the coefficients (:func:`effects_vector`)."""
BODY_TEXT_NAME = "quadfl_effects_body"
"""Name of the custom text that holds the free body's name, for :func:`finish_effects`."""
MAGIC = 18_000_001.0
"""Slot 0 of the coefficients: layout tag and version (layout 1)."""

SLOT_MAGIC = 0
SLOT_BODY = 1
SLOT_DOF = 2
SLOT_ACT = 3
SLOT_WIND = 4
SLOT_K_ETA = 5
SLOT_K_M = 6
SLOT_TAU_M = 7
SLOT_SPEED_MIN = 8
SLOT_SPEED_MAX = 9
SLOT_YAW = 10
SLOT_ROTOR_POS = 14
SLOT_COM = 26
SLOT_AERO_ON = 29
SLOT_AERO = 30  # c_Dx, c_Dy, c_Dz, k_d, k_z, k_flap, k_h
SLOT_GROUND_ON = 37
SLOT_GROUND = 38  # rotor_radius, floor_height, min_height_ratio
LAYOUT_SIZE = 41
"""Number of float64 slots of the coefficient vector."""

N_ROTORS = 4
_AERO_KEYS = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_flap", "k_h")


# ---- the coefficients ---------------------------------------------------------------------------------


def effects_vector(
    params: QuadParams,
    rotor: RotorModel,
    aero: AeroModel | None,
    ground: GroundEffect | None,
    body_id: int,
    dof_adr: int,
    *,
    act_adr: int = 0,
    wind_adr: int = 0,
) -> FloatArray:
    """The coefficient vector the callback reads (layout in the module docstring).

    Parameters
    ----------
    params : QuadParams
        The vehicle: ``rotor_positions`` (from the body origin, B) [m], ``rotor_yaw_signs``, ``com`` [m].
    rotor : RotorModel
        k_eta, k_m, tau_m and the speed limits.
    aero : AeroModel or None
        Aerodynamic coefficients; None switches every aerodynamic term off.
    ground : GroundEffect or None
        Ground effect; None switches it off.
    body_id : int
        Body id of the free body (-1: not yet known, :func:`finish_effects` fills it).
    dof_adr : int
        Dof address of its free joint (-1: not yet known).
    act_adr : int, optional
        ``act`` address of rotor 1's speed (rotors 1..4 follow).
    wind_adr : int, optional
        ``userdata`` address of the 3 wind slots.

    Returns
    -------
    ndarray, (LAYOUT_SIZE,)
        The coefficients.
    """
    positions = np.asarray(params.rotor_positions, dtype=float)
    if positions.shape != (N_ROTORS, 3):
        raise VehicleError(
            f"rotor_positions: the effects need {N_ROTORS} rotors, got shape {positions.shape}", "rotor_positions"
        )
    vec = np.zeros(LAYOUT_SIZE)
    vec[SLOT_MAGIC] = MAGIC
    vec[SLOT_BODY] = body_id
    vec[SLOT_DOF] = dof_adr
    vec[SLOT_ACT] = act_adr
    vec[SLOT_WIND] = wind_adr
    vec[SLOT_K_ETA] = rotor.k_eta
    vec[SLOT_K_M] = rotor.k_m
    vec[SLOT_TAU_M] = rotor.tau_m
    vec[SLOT_SPEED_MIN] = rotor.rotor_speed_min
    vec[SLOT_SPEED_MAX] = rotor.rotor_speed_max
    vec[SLOT_YAW : SLOT_YAW + N_ROTORS] = params.rotor_yaw_signs
    vec[SLOT_ROTOR_POS : SLOT_ROTOR_POS + 3 * N_ROTORS] = positions.ravel()
    vec[SLOT_COM : SLOT_COM + 3] = params.com
    if aero is not None:
        vec[SLOT_AERO_ON] = 1.0
        vec[SLOT_AERO : SLOT_AERO + len(_AERO_KEYS)] = [getattr(aero, k) for k in _AERO_KEYS]
    if ground is not None:
        vec[SLOT_GROUND_ON] = 1.0
        vec[SLOT_GROUND : SLOT_GROUND + 3] = (ground.rotor_radius, ground.floor_height, ground.min_height_ratio)
    return vec


@dataclass(frozen=True)
class _Decoded:
    """The coefficients as the pure formulas take them."""

    body: int
    dof: int
    act: int
    wind: int
    rotor: RotorModel
    aero: AeroModel | None
    ground: GroundEffect | None
    yaw_signs: FloatArray
    positions_B: FloatArray  # from the body origin (4, 3) [m]
    com_B: FloatArray  # (3,) [m]


def _decode(vec: FloatArray) -> _Decoded:
    """The coefficients of one model (or one batch row) as dataclasses."""
    rotor = RotorModel(
        k_eta=float(vec[SLOT_K_ETA]),
        k_m=float(vec[SLOT_K_M]),
        tau_m=float(vec[SLOT_TAU_M]),
        rotor_speed_min=float(vec[SLOT_SPEED_MIN]),
        rotor_speed_max=float(vec[SLOT_SPEED_MAX]),
    )
    aero = (
        AeroModel(**{k: float(vec[SLOT_AERO + i]) for i, k in enumerate(_AERO_KEYS)})
        if vec[SLOT_AERO_ON] != 0.0
        else None
    )
    ground = (
        GroundEffect(float(vec[SLOT_GROUND]), float(vec[SLOT_GROUND + 1]), float(vec[SLOT_GROUND + 2]))
        if vec[SLOT_GROUND_ON] != 0.0
        else None
    )
    return _Decoded(
        body=int(vec[SLOT_BODY]),
        dof=int(vec[SLOT_DOF]),
        act=int(vec[SLOT_ACT]),
        wind=int(vec[SLOT_WIND]),
        rotor=rotor,
        aero=aero,
        ground=ground,
        yaw_signs=np.array(vec[SLOT_YAW : SLOT_YAW + N_ROTORS]),
        positions_B=np.array(vec[SLOT_ROTOR_POS : SLOT_ROTOR_POS + 3 * N_ROTORS]).reshape(N_ROTORS, 3),
        com_B=np.array(vec[SLOT_COM : SLOT_COM + 3]),
    )


def find_effects(model: mujoco.MjModel) -> int:
    """Index of the model's effects numeric (first of size LAYOUT_SIZE with slot 0 == MAGIC), -1 if none."""
    for k in range(model.nnumeric):
        adr = int(model.numeric_adr[k])
        if int(model.numeric_size[k]) == LAYOUT_SIZE and model.numeric_data[adr] == MAGIC:
            return k
    return -1


def _coefficients(model: mujoco.MjModel) -> FloatArray | None:
    """A view of the model's coefficient vector, or None."""
    k = find_effects(model)
    if k < 0:
        return None
    adr = int(model.numeric_adr[k])
    return model.numeric_data[adr : adr + LAYOUT_SIZE]


# ---- building the model ---------------------------------------------------------------------------------


def add_effects(
    spec: mujoco.MjSpec,
    params: QuadParams,
    rotor: RotorModel,
    aero: AeroModel | None,
    ground: GroundEffect | None,
    body: str,
) -> None:
    """Make a vehicle's MjSpec a rotor-speed plant whose forces come from the passive callback (before compile).

    Every actuator (there must be 4, rotor i driving ``params.rotor_positions[i]``) becomes a filter
    act' = (ctrl - act) / tau_m (``dynprm[0] = rotor.tau_m``), so ``act`` is omega [rad/s] and ``ctrl``
    omega_cmd [rad/s]; its gain and bias are 0, so it applies no force itself. Keyframes' controls,
    written as rotor forces [N], become the speeds ``commanded_rotor_speeds(rotor, ctrl)``, with the
    rotors already at that speed (``act``). Adds the numeric :data:`NUMERIC_NAME` (body id and dof
    address -1 until :func:`finish_effects`), the text :data:`BODY_TEXT_NAME` with ``body``, and 3
    ``userdata`` slots for the wind (``spec.nuserdata`` grows by 3; the wind is 0 at reset).

    Parameters
    ----------
    spec : mujoco.MjSpec
        The vehicle's spec (:meth:`quadfl.model.vehicle.Vehicle.spec`), edited in place.
    params : QuadParams
        The vehicle's geometry (rotor positions, yaw signs, COM).
    rotor, aero, ground : RotorModel, AeroModel or None, GroundEffect or None
        The effects' constants (None: off).
    body : str
        Name of the free body.
    """
    if spec.body(body) is None:
        raise VehicleError(f"body: no body {body!r} in the MuJoCo model", "body")
    actuators = list(spec.actuators)
    if len(actuators) != N_ROTORS:
        raise VehicleError(f"actuators: the rotor effects need {N_ROTORS} actuators, got {len(actuators)}", "actuators")
    for name in (NUMERIC_NAME, BODY_TEXT_NAME):
        if any(el.name == name for el in [*spec.numerics, *spec.texts]):
            raise VehicleError(f"{name}: the MuJoCo model already has the rotor effects", name)
    for act in actuators:
        act.dyntype = mujoco.mjtDyn.mjDYN_FILTER
        act.dynprm = np.r_[rotor.tau_m, np.zeros(len(act.dynprm) - 1)]
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.gainprm = np.zeros(len(act.gainprm))
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        act.biasprm = np.zeros(len(act.biasprm))
    for key in spec.keys:
        ctrl = np.asarray(key.ctrl, dtype=float)
        if ctrl.size == N_ROTORS:
            speeds = commanded_rotor_speeds(rotor, ctrl)
            key.ctrl = speeds
            key.act = speeds.copy()
    wind_adr = int(spec.nuserdata)
    spec.nuserdata = wind_adr + 3
    vec = effects_vector(params, rotor, aero, ground, -1, -1, act_adr=0, wind_adr=wind_adr)
    spec.add_numeric(name=NUMERIC_NAME, data=vec.tolist())
    spec.add_text(name=BODY_TEXT_NAME, data=body)


def finish_effects(model: mujoco.MjModel) -> None:
    """Write the compiled ids (body, free-joint dof, rotor ``act``) into the model's coefficients (after compile).

    Parameters
    ----------
    model : mujoco.MjModel
        A model compiled from a spec given :func:`add_effects`; edited in place (before a Batch is made
        of it, so that every simulation's row carries the ids).
    """
    vec = _coefficients(model)
    text = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, BODY_TEXT_NAME)
    if vec is None or text < 0:
        raise VehicleError(
            f"{NUMERIC_NAME}: the model has no rotor effects (add_effects before compiling)", NUMERIC_NAME
        )
    adr, size = int(model.text_adr[text]), int(model.text_size[text])
    body = bytes(model.text_data[adr : adr + size]).split(b"\0")[0].decode()
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if b < 0:
        raise VehicleError(f"body: no body {body!r} in the MuJoCo model", "body")
    jnt = int(model.body_jntadr[b])
    if jnt < 0 or model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
        raise VehicleError(f"body: {body!r} has no free joint as its first joint", "body")
    if model.nu != N_ROTORS:
        raise VehicleError(f"actuators: the rotor effects need {N_ROTORS} actuators, got {model.nu}", "actuators")
    act = model.actuator_actadr
    if not all(model.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_FILTER for i in range(N_ROTORS)) or not np.array_equal(
        act, act[0] + np.arange(N_ROTORS)
    ):
        raise VehicleError("actuators: the rotors' actuators must be 4 contiguous filters (add_effects)", "actuators")
    both = mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER
    if model.opt.disableflags & both == both:
        raise VehicleError(
            "option.disableflags: springs and dampers both disabled skip mjcb_passive (the rotor forces); "
            "enable one of them",
            "option.disableflags",
        )
    if int(vec[SLOT_WIND]) + 3 > model.nuserdata:
        raise VehicleError(f"nuserdata: the wind needs 3 userdata slots from {int(vec[SLOT_WIND])}", "nuserdata")
    vec[SLOT_BODY] = b
    vec[SLOT_DOF] = int(model.jnt_dofadr[jnt])
    vec[SLOT_ACT] = int(act[0])


def wind_slice(model: mujoco.MjModel) -> slice:
    """The ``userdata`` columns of the wind velocity wind_W [m/s] (for ``Batch.userdata[:, wind_slice(m)]``)."""
    vec = _coefficients(model)
    if vec is None:
        raise VehicleError(f"{NUMERIC_NAME}: the model has no rotor effects", NUMERIC_NAME)
    adr = int(vec[SLOT_WIND])
    return slice(adr, adr + 3)


def set_wind(data: mujoco.MjData, wind_W: npt.ArrayLike) -> None:
    """Write the wind velocity in the world frame [m/s]; the caller holds it over the step.

    Parameters
    ----------
    data : mujoco.MjData
        The simulation's data (of a model with the effects).
    wind_W : array_like, (3,)
        Wind velocity in W [m/s].
    """
    data.userdata[wind_slice(data.model)] = np.asarray(wind_W, dtype=float)


# ---- the reference callback (numpy) --------------------------------------------------------------------


def python_passive(m: mujoco.MjModel, d: mujoco.MjData) -> None:
    """The passive callback in numpy: adds the rotor and aerodynamic wrench to ``d.qfrc_passive``.

    A model without the effects numeric is left untouched. The wrench is
    :func:`quadfl.model.rotor.body_wrench_B` at the data's state (module docstring), applied as the free
    joint's generalized force (F_W on the linear dofs, M_B + com_B x F_B on the angular dofs).

    Parameters
    ----------
    m : mujoco.MjModel
        The model.
    d : mujoco.MjData
        Its data, with kinematics computed (``xpos``, ``xmat``); ``qfrc_passive`` is added to.
    """
    vec = _coefficients(m)
    if vec is None:
        return
    c = _decode(vec)
    if c.body < 0 or c.dof < 0:
        raise VehicleError(f"{NUMERIC_NAME}: body id not set (call finish_effects after compiling)", NUMERIC_NAME)
    R = d.xmat[c.body].reshape(3, 3)
    v_origin_W = d.qvel[c.dof : c.dof + 3]
    omega_B = d.qvel[c.dof + 3 : c.dof + 6]
    v_com_W = v_origin_W + R @ np.cross(omega_B, c.com_B)
    wind_W = d.userdata[c.wind : c.wind + 3]
    v_air_B = R.T @ (v_com_W - wind_W)
    speeds = d.act[c.act : c.act + N_ROTORS]
    gain = None
    if c.ground is not None:
        hub_z_W = d.xpos[c.body][2] + (c.positions_B @ R.T)[:, 2]
        gain = ground_effect_gain(c.ground, hub_z_W)
    force_B, moment_B = body_wrench_B(
        c.rotor, c.aero, c.positions_B - c.com_B, c.yaw_signs, v_air_B, omega_B, speeds, thrust_gain=gain
    )
    d.qfrc_passive[c.dof : c.dof + 3] += R @ force_B
    d.qfrc_passive[c.dof + 3 : c.dof + 6] += moment_B + np.cross(c.com_B, force_B)


# ---- struct offsets ----------------------------------------------------------------------------------------

_MODEL_POINTERS = ("numeric_adr", "numeric_size", "numeric_data")
_DATA_POINTERS = ("qvel", "act", "qfrc_passive", "userdata", "xpos", "xmat")


@dataclass(frozen=True)
class StructOffsets:
    """Byte offsets of the fields the compiled callback reads, in ``mjModel`` and ``mjData``.

    Attributes
    ----------
    nnumeric : int
        ``mjModel.nnumeric`` (int64).
    numeric_adr, numeric_size, numeric_data : int
        ``mjModel`` pointers (int32*, int32*, mjtNum*).
    qvel, act, qfrc_passive, userdata, xpos, xmat : int
        ``mjData`` pointers (mjtNum*).
    """

    nnumeric: int
    numeric_adr: int
    numeric_size: int
    numeric_data: int
    qvel: int
    act: int
    qfrc_passive: int
    userdata: int
    xpos: int
    xmat: int

    def as_tuple(self) -> tuple[int, ...]:
        """The offsets in the order of the fields."""
        return (
            self.nnumeric,
            self.numeric_adr,
            self.numeric_size,
            self.numeric_data,
            self.qvel,
            self.act,
            self.qfrc_passive,
            self.userdata,
            self.xpos,
            self.xmat,
        )


_CTYPES_SCALARS: dict[str, Any] = {
    "int": ctypes.c_int,
    "unsigned int": ctypes.c_uint,
    "char": ctypes.c_char,
    "unsigned char": ctypes.c_ubyte,
    "mjtByte": ctypes.c_ubyte,
    "mjtBool": ctypes.c_bool,
    "mjtNum": ctypes.c_double,
    "float": ctypes.c_float,
    "double": ctypes.c_double,
    "mjtSize": ctypes.c_int64,
    "size_t": ctypes.c_size_t,
    "uintptr_t": ctypes.c_size_t,
    "uint64_t": ctypes.c_uint64,
    "int64_t": ctypes.c_int64,
    "uint8_t": ctypes.c_uint8,
}


def _declared_struct(name: str) -> Any:
    """A ctypes Structure of a MuJoCo struct built from ``mujoco.introspect`` (the headers of this version)."""
    from mujoco.introspect import ast_nodes, structs

    made: dict[str, Any] = {}

    def ctype(t: Any) -> Any:
        if isinstance(t, ast_nodes.PointerType):
            return ctypes.c_void_p
        if isinstance(t, ast_nodes.ArrayType):
            inner = ctype(t.inner_type)
            for extent in reversed(t.extents):
                inner = inner * extent
            return inner
        if isinstance(t, ast_nodes.AnonymousStructDecl):
            return make("anon", t.fields, isinstance(t, ast_nodes.AnonymousUnionDecl))
        if isinstance(t, ast_nodes.ValueType):
            if t.name in _CTYPES_SCALARS:
                return _CTYPES_SCALARS[t.name]
            if t.name in structs.STRUCTS:
                if t.name not in made:
                    made[t.name] = make(t.name, structs.STRUCTS[t.name].fields, False)
                return made[t.name]
        raise TypeError(f"no ctypes type for {t!r}")

    def make(label: str, fields: Any, union: bool) -> Any:
        members = [
            (f.name, ctype(f.type)) if isinstance(f, ast_nodes.StructFieldDecl) else (f"_anon{i}", ctype(f))
            for i, f in enumerate(fields)
        ]
        return type(label, (ctypes.Union if union else ctypes.Structure,), {"_fields_": members})

    return make(name, structs.STRUCTS[name].fields, False)


_PROBE_XML = """
<mujoco>
  <size nuserdata="{nuser}"/>
  <custom>{numerics}</custom>
  <worldbody>{bodies}</worldbody>
  <actuator>{actuators}</actuator>
  <sensor>{sensors}</sensor>
</mujoco>
"""


def _probe(
    n_bodies: int, n_numeric: int, n_user: int, n_act: int, n_sensor: int
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A small model with every array the callback reads non-empty, of chosen sizes."""
    bodies = "".join(
        f"<body name='b{i}' pos='{i} 0 0'><freejoint name='j{i}'/><geom size='.1'/></body>" for i in range(n_bodies)
    )
    numerics = "".join(f"<numeric name='n{i}' data='{' '.join(['1'] * (i + 2))}'/>" for i in range(n_numeric))
    actuators = "".join("<general joint='j0' gear='0 0 1 0 0 0' dyntype='filter' dynprm='0.1'/>" for _ in range(n_act))
    sensors = "".join(f"<framepos objtype='body' objname='b{i}'/>" for i in range(n_sensor))
    model = mujoco.MjModel.from_xml_string(
        _PROBE_XML.format(nuser=n_user, numerics=numerics, bodies=bodies, actuators=actuators, sensors=sensors)
    )
    return model, mujoco.MjData(model)


def _scan(address: int, size: int, value: int) -> set[int]:
    """8-byte aligned offsets in [address, address + size) that hold ``value`` (as a 64-bit word)."""
    words = np.frombuffer(ctypes.string_at(address, size - size % 8), dtype=np.uint64)
    return {8 * int(i) for i in np.flatnonzero(words == np.uint64(value))}


def discover_offsets() -> StructOffsets:
    """Find the byte offsets of the callback's fields by scanning two differently sized models' structs.

    A field's offset holds the known array address (``d.qvel.ctypes.data``, ...) or size (``nnumeric``)
    in both probe models. MuJoCo points an empty array at the start of the next array of its buffer, so
    a few empty fields just before the wanted one (struct order is buffer order: both come from
    ``mjxmacro.h``) can hold the same address; the probes differ in which arrays are empty, and the
    wanted field is the last of the offsets that both probes share. That offset must equal the one the
    declared layout (``mujoco.introspect``, this version's headers) gives. The scan never reads past
    the declared struct size.

    Returns
    -------
    StructOffsets
        The offsets.

    Raises
    ------
    RuntimeError
        A field is not found, or not where the declared layout puts it (one line naming the field).
    """
    model_struct = _declared_struct("mjModel")
    data_struct = _declared_struct("mjData")
    model_size, data_size = ctypes.sizeof(model_struct), ctypes.sizeof(data_struct)
    probes = [_probe(2, 5, 3, 4, 0), _probe(5, 11, 9, 7, 2)]
    fields = [("nnumeric", True), *((f, True) for f in _MODEL_POINTERS), *((f, False) for f in _DATA_POINTERS)]
    found: dict[str, int] = {}
    for field, is_model in fields:
        shared: set[int] | None = None
        for model, data in probes:
            obj = model if is_model else data
            value = int(model.nnumeric) if field == "nnumeric" else int(getattr(obj, field).ctypes.data)
            hits = _scan(int(obj._address), model_size if is_model else data_size, value)
            shared = hits if shared is None else shared & hits
        if not shared or (field == "nnumeric" and len(shared) != 1):
            raise RuntimeError(f"{field}: {len(shared or ())} offsets hold its value in both probe models")
        offset = max(shared)
        declared = getattr(model_struct if is_model else data_struct, field).offset
        if offset != declared:
            raise RuntimeError(f"{field}: found at byte {offset}, declared at byte {declared}")
        found[field] = offset
    return StructOffsets(**found)


OFFSETS: StructOffsets | None
OFFSETS_ERROR: str | None
try:
    OFFSETS, OFFSETS_ERROR = discover_offsets(), None
except Exception as _exc:  # noqa: BLE001 - any failure means: no compiled callback
    OFFSETS, OFFSETS_ERROR = None, " ".join(f"{type(_exc).__name__}: {_exc}".split())


# ---- the compiled callback -------------------------------------------------------------------------------


def _to_int_typing(typingctx: Any, ptr: Any) -> Any:
    """A raw pointer (``void*``) as an int64 address."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.ptrtoint(args[0], context.get_value_type(types.int64))

    return types.int64(ptr), codegen


_to_int: Any = intrinsic(_to_int_typing)


def _f64_typing(typingctx: Any, addr: Any) -> Any:
    """An int64 address as a ``double*``."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return types.CPointer(types.float64)(types.int64), codegen


_f64: Any = intrinsic(_f64_typing)


def _i64_typing(typingctx: Any, addr: Any) -> Any:
    """An int64 address as an ``int64_t*`` (pointers and ``mjtSize`` fields)."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int64)))

    return types.CPointer(types.int64)(types.int64), codegen


_i64: Any = intrinsic(_i64_typing)


def _i32_typing(typingctx: Any, addr: Any) -> Any:
    """An int64 address as an ``int*``."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int32)))

    return types.CPointer(types.int32)(types.int64), codegen


_i32: Any = intrinsic(_i32_typing)


def _engine_wrench() -> Any:
    """The rotors' and the air's wrench, :func:`quadfl.sim.engine.plant.rotor_air_wrench` (the one
    scalar home, shared with the analytic plant's kernel), as the engine's own numba dispatcher
    (:func:`quadfl.sim.engine.kernels.jit`): the callback calls it with the argument types of the
    analytic plant's call, so the specialization the engine's build compiled and cached is loaded,
    not compiled a second time."""
    from quadfl.sim.engine import kernels

    kernels.jit()
    return kernels.rotor_air_wrench


_rotor_air_wrench: Any = None  # what the callback calls (a module global, so that the callback is cached)


def _build_compiled(offsets: tuple[int, ...]) -> Any:
    """The numba ``cfunc`` of the passive callback: the operations of :func:`python_passive` and
    ``body_wrench_B`` in scalar form, in the same order (the wrench itself in
    :func:`quadfl.sim.engine.plant.rotor_air_wrench`, which the analytic kernel calls too).

    The struct offsets are closure values, which numba hashes into its cache key: a cached callback
    compiled for another MuJoCo layout is never loaded.
    """
    global _rotor_air_wrench
    if _rotor_air_wrench is None:
        _rotor_air_wrench = _engine_wrench()
    (o_nnum, o_nadr, o_nsize, o_ndata, o_qvel, o_act, o_qfrc, o_user, o_xpos, o_xmat) = offsets
    size = LAYOUT_SIZE
    magic = MAGIC

    def passive(m_ptr: Any, d_ptr: Any) -> None:
        m = _to_int(m_ptr)
        d = _to_int(d_ptr)
        nnum = _i64(m + o_nnum)[0]
        if nnum <= 0:
            return
        nadr = numba.carray(_i32(_i64(m + o_nadr)[0]), nnum)
        nsize = numba.carray(_i32(_i64(m + o_nsize)[0]), nnum)
        ndata = _i64(m + o_ndata)[0]
        found = -1
        for k in range(nnum):
            if nsize[k] == size and numba.carray(_f64(ndata + 8 * nadr[k]), 1)[0] == magic:
                found = k
                break
        if found < 0:
            return
        c = numba.carray(_f64(ndata + 8 * nadr[found]), size)
        body = int(c[SLOT_BODY])
        dof = int(c[SLOT_DOF])
        if body < 0 or dof < 0:  # not finished: make the step fail loudly (MuJoCo's bad-qacc warning)
            numba.carray(_f64(_i64(d + o_qfrc)[0]), 1)[0] = math.nan
            return
        R = numba.carray(_f64(_i64(d + o_xmat)[0] + 72 * body), 9)
        xo = numba.carray(_f64(_i64(d + o_xpos)[0] + 24 * body), 3)
        qv = numba.carray(_f64(_i64(d + o_qvel)[0] + 8 * dof), 6)
        om = numba.carray(_f64(_i64(d + o_act)[0] + 8 * int(c[SLOT_ACT])), 4)
        wind = numba.carray(_f64(_i64(d + o_user)[0] + 8 * int(c[SLOT_WIND])), 3)
        qf = numba.carray(_f64(_i64(d + o_qfrc)[0] + 8 * dof), 6)
        cx = c[SLOT_COM]
        cy = c[SLOT_COM + 1]
        cz = c[SLOT_COM + 2]
        wx = qv[3]
        wy = qv[4]
        wz = qv[5]
        # v_COM_W = v + R (omega_B x com_B); v_air_B = R^T (v_COM_W - wind_W)
        ax = wy * cz - wz * cy
        ay = wz * cx - wx * cz
        az = wx * cy - wy * cx
        ux = qv[0] + (R[0] * ax + R[1] * ay + R[2] * az) - wind[0]
        uy = qv[1] + (R[3] * ax + R[4] * ay + R[5] * az) - wind[1]
        uz = qv[2] + (R[6] * ax + R[7] * ay + R[8] * az) - wind[2]
        vx = R[0] * ux + R[3] * uy + R[6] * uz
        vy = R[1] * ux + R[4] * uy + R[7] * uz
        vz = R[2] * ux + R[5] * uy + R[8] * uz
        fx, fy, fz, mx, my, mz = _rotor_air_wrench(
            om,
            c[SLOT_ROTOR_POS : SLOT_ROTOR_POS + 12],
            cx,
            cy,
            cz,
            c[SLOT_YAW : SLOT_YAW + 4],
            xo[2],
            R[6],
            R[7],
            R[8],
            vx,
            vy,
            vz,
            wx,
            wy,
            wz,
            c[SLOT_K_ETA],
            c[SLOT_K_M],
            c[SLOT_AERO : SLOT_AERO + 7],
            c[SLOT_AERO_ON] != 0.0,
            c[SLOT_GROUND : SLOT_GROUND + 3],
            c[SLOT_GROUND_ON] != 0.0,
        )
        qf[0] += R[0] * fx + R[1] * fy + R[2] * fz
        qf[1] += R[3] * fx + R[4] * fy + R[5] * fz
        qf[2] += R[6] * fx + R[7] * fy + R[8] * fz
        qf[3] += mx + (cy * fz - cz * fy)
        qf[4] += my + (cz * fx - cx * fz)
        qf[5] += mz + (cx * fy - cy * fx)

    signature = types.void(types.voidptr, types.voidptr)
    from quadfl.sim.engine import compiling
    from quadfl.sim.engine import kernels as engine_kernels

    try:  # cached beside the kernels it compiles in (rotor_air_wrench): recompiled when any of them changes
        with compiling.cache_dir_set(engine_kernels.cache_dir()):
            return numba.cfunc(signature, cache=True, fastmath=False)(passive)
    except RuntimeError:  # no writable cache directory (an installed package): compile each session
        return numba.cfunc(signature, cache=False, fastmath=False)(passive)


_COMPILED: list[Any] = []  # the cfunc, kept alive while MuJoCo holds its address


def _compiled_callback() -> Any | None:
    """The compiled callback as a ctypes function (compiled or loaded from numba's cache once), or None."""
    if _COMPILED:
        return _COMPILED[0].ctypes
    if OFFSETS is None:
        return None
    _COMPILED.append(_build_compiled(OFFSETS.as_tuple()))
    return _COMPILED[0].ctypes


_INSTALL_LOCK = threading.Lock()


def unavailable_message() -> str:
    """The one line that refuses a plant with rotor speeds where the compiled callback is unavailable."""
    return (
        "vehicle.rotor: rotor speeds need quadfl's compiled passive-force callback, which is unavailable with "
        f"this MuJoCo ({OFFSETS_ERROR or 'its struct offsets were not found'})"
    )


def install_callback() -> None:
    """Install the compiled callback as ``mjcb_passive``, once per process (again only if something
    else replaced it). It reads its coefficients from each model it is called with and leaves every
    model without quadfl's numeric alone, so it stays installed for every run, on every thread and
    every ``mujoco.batch`` Batch, and nothing uninstalls it.

    Raises
    ------
    ScenarioError
        One line (:func:`unavailable_message`) where the callback cannot be compiled here (the struct
        offsets of this MuJoCo were not found): a Python callback would fly 80-100x slower, and a
        ``mujoco.batch`` Batch refuses one.
    """
    from quadfl.errors import ScenarioError

    try:
        native = _compiled_callback()
    except Exception as exc:  # noqa: BLE001 - numba's errors: refuse in one line
        raise ScenarioError(f"{unavailable_message()}; {' '.join(f'{type(exc).__name__}: {exc}'.split())}") from None
    if native is None:
        raise ScenarioError(unavailable_message())
    with _INSTALL_LOCK:
        if mujoco.get_mjcb_passive() is not native:
            mujoco.set_mjcb_passive(native)


@contextlib.contextmanager
def effects_callback(compiled: bool = True) -> Iterator[None]:
    """The effects' passive callback for the duration.

    Parameters
    ----------
    compiled : bool, optional
        True: :func:`install_callback` (installed for good: leaving the context uninstalls nothing).
        False: :func:`python_passive`, the numpy reference, for the duration only (tests and
        benchmarks compare against it; not for runs on several threads), then the compiled callback
        where it was installed before.
    """
    if compiled:
        install_callback()
        yield
        return
    with _INSTALL_LOCK:
        previous = mujoco.get_mjcb_passive()
        mujoco.set_mjcb_passive(python_passive)
    try:
        yield
    finally:
        with _INSTALL_LOCK:
            mujoco.set_mjcb_passive(previous)
