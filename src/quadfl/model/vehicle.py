"""Any vehicle: presets, the ``[vehicle]`` / ``[plant]`` scenario tables, generated and imported MJCF.

A :class:`Vehicle` couples the parameters the controller and the analytic plant use
(:class:`~quadfl.model.params.QuadParams`: mass, full inertia tensor about the COM in the body frame, the
allocation B of eq. (1) generalised, actuator limits) with the MuJoCo model that is simulated:

* ``preset = "paper"`` (the default): Table 1 and ``models/quadrotor.xml`` itself, unchanged;
* other presets and explicit parameters: the model is generated with ``mujoco.MjSpec`` from
  ``models/quadrotor.xml`` as the template (inertial, rotor sites, yaw gears and visuals follow the
  vehicle), so there is still one model file;
* ``mjcf = "PATH"``: a user's model; mass, COM, inertia and B are read from the compiled model
  (:func:`import_mjcf`), and a model the paper's law cannot fly is refused with one line.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from quadfl.errors import LogError, ScenarioError, VehicleError, did_you_mean
from quadfl.model.params import (
    FRAMES,
    MAX_MAGNITUDE,
    PAPER_PARAMS,
    PLUS_DIRECTIONS,
    X_DIRECTIONS,
    QuadParams,
    allocation_from_rotors,
)
from quadfl.model.rotor import (
    HUMMINGBIRD_AERO,
    HUMMINGBIRD_PARAMS,
    HUMMINGBIRD_ROTOR,
    AeroModel,
    RotorModel,
    check_constant,
)
from quadfl.model.template import model_path

__all__ = [
    "Vehicle",
    "PRESETS",
    "PRESET_ROTORS",
    "PRESET_AERO",
    "PRESET_ROTOR_RADIUS",
    "PAPER_VEHICLE",
    "parse_vehicle",
    "import_mjcf",
    "generate_spec",
    "check_mjcf_size",
    "set_body_inertia",
    "principal_inertia",
    "vehicle_from_metadata",
    "vehicle_from_option",
    "vehicle_from_toml",
    "apply_plant_params",
]

# ---- presets ----------------------------------------------------------------------------------------

PRESETS: dict[str, dict[str, Any]] = {
    # Table 1 of the paper on the '+' layout of eq. (1); models/quadrotor.xml.
    "paper": {},
    # Crazyflie 2.0 class micro quad (28 g), X frame, after J. Foerster, "System identification of
    # the Crazyflie 2.0 nano quadrocopter" (BA thesis, ETH Zurich, 2015), as used by Bitcraze's
    # firmware (controller_lee.c) and Landry (MIT, 2015): the full inertia tensor has products.
    "crazyflie": {
        "name": "crazyflie",
        "mass": 0.028,  # kg
        "inertia": [
            [16.571710e-6, 0.830806e-6, 0.718277e-6],  # kg m^2, body frame, about the COM
            [0.830806e-6, 16.655602e-6, 1.800197e-6],
            [0.718277e-6, 1.800197e-6, 29.261652e-6],
        ],
        "arm_length": 0.046,  # m, centre to rotor (0.092 m motor to motor)
        "frame": "x",
        "c": 0.005964552,  # m, torque-to-thrust ratio k_M / k_F
        "rotor_limits": [0.0, 1.28192e-8 * 2618.0**2],  # k_F (1.28192e-8 N s^2) * (2618 rad/s max)^2 = 0.0879 N
    },
    # 3DR Iris class X frame (1.5 kg), from PX4's Gazebo model iris.sdf: base_link mass and inertia,
    # rotor_0..3 poses (front arms 0.22 m, rear arms 0.20 m off the x axis: unequal arms),
    # motorConstant 5.84e-6 N s^2, momentConstant 0.06 m, maxRotVelocity 1100 rad/s.
    # PX4 order (rotor_0 front-right ccw, rotor_1 back-left ccw, rotor_2 front-left cw, rotor_3
    # back-right cw) renumbered to quadfl's: 1 front-right, 2 back-right, 3 back-left, 4 front-left.
    "iris": {
        "name": "iris",
        "mass": 1.5,  # kg
        "inertia": [0.029125, 0.029125, 0.055225],  # kg m^2
        "rotor_positions": [[0.13, -0.22, 0.023], [-0.13, -0.20, 0.023], [-0.13, 0.20, 0.023], [0.13, 0.22, 0.023]],
        "rotor_spin": [-1, 1, -1, 1],  # ccw rotors (reaction -c f): front-right and back-left
        "c": 0.06,  # momentConstant [m]
        "rotor_limits": [0.0, 5.84e-6 * 1100.0**2],  # 7.07 N per rotor
    },
    # The AscTec Hummingbird as RotorPy parameterises it (rotorpy/vehicles/hummingbird_params.py,
    # rotorpy 3.0.0; quadfl.model.rotor.HUMMINGBIRD_PARAMS holds the numbers and their sources).
    "hummingbird": {
        "name": "hummingbird",
        "mass": HUMMINGBIRD_PARAMS.mass,
        "inertia": [HUMMINGBIRD_PARAMS.Ixx, HUMMINGBIRD_PARAMS.Iyy, HUMMINGBIRD_PARAMS.Izz],
        "rotor_positions": HUMMINGBIRD_PARAMS.rotor_positions.tolist(),
        "rotor_spin": list(HUMMINGBIRD_PARAMS.rotor_spin),
        "c": HUMMINGBIRD_ROTOR.yaw_factor,  # k_m / k_eta [m]
        "rotor_limits": list(HUMMINGBIRD_ROTOR.thrust_limits),  # k_eta (0, 1500 rad/s)^2: 0 .. 12.5 N
    },
}
"""Built-in vehicles, each a ``[vehicle]`` table with the source of every number."""

PRESET_ROTORS: dict[str, RotorModel] = {
    # Foerster (2015), as the crazyflie preset: k_F = 1.28192e-8 N s^2, k_M = c k_F with c = 0.005964552 m,
    # 2618 rad/s the top speed of the preset's rotor limit; tau_m = 0.072 s from RotorPy's
    # crazyflie_params.py (after Eschmann et al., "Data-driven system identification of quadrotors
    # subject to motor delays", 2024, arXiv:2404.07837).
    "crazyflie": RotorModel(
        k_eta=1.28192e-8, k_m=0.005964552 * 1.28192e-8, tau_m=0.072, rotor_speed_min=0.0, rotor_speed_max=2618.0
    ),
    # PX4's Gazebo iris.sdf (motor plugin): motorConstant 5.84e-6 N s^2, momentConstant 0.06 m,
    # timeConstantUp 0.0125 s (the spin-up constant; spin-down is 0.025 s, one tau_m here), maxRotVelocity 1100 rad/s.
    "iris": RotorModel(k_eta=5.84e-6, k_m=0.06 * 5.84e-6, tau_m=0.0125, rotor_speed_min=0.0, rotor_speed_max=1100.0),
    "hummingbird": HUMMINGBIRD_ROTOR,
}
"""Rotor constants (``[vehicle.rotor]``, RotorPy's keys) of the presets that have them, with sources;
an empty ``[vehicle.rotor]`` table takes these. The paper gives none (Table 1 has no rotor model)."""

PRESET_AERO: dict[str, AeroModel] = {
    # RotorPy crazyflie_params.py: frame drag 0, rotor drag k_d = 10.2506e-7, induced inflow k_z = 7.553e-7 kg/rad.
    "crazyflie": AeroModel(k_d=10.2506e-07, k_z=7.553e-07),
    # iris.sdf rotorDragCoefficient 8.06428e-5 kg/rad (Gazebo's H-force -|omega| k v_perp, RotorPy's k_d);
    # its rollingMomentCoefficient acts along v_perp, not RotorPy's flapping axis, so k_flap = 0; no frame drag given.
    "iris": AeroModel(k_d=8.06428e-05),
    "hummingbird": HUMMINGBIRD_AERO,
}
"""Aerodynamic coefficients (``[vehicle.aero]``, RotorPy's keys) of the presets that have them, with sources."""

PRESET_ROTOR_RADIUS: dict[str, float] = {
    "crazyflie": 0.0225,  # 45 mm propellers (Bitcraze Crazyflie 2.x) [m]
    "iris": 0.127,  # 10 x 4.7 in propellers (3DR Iris) [m]
    "hummingbird": 0.1016,  # 8 in propellers (AscTec Hummingbird) [m]
}
"""Rotor radii [m] of the presets (``[realism.ground_effect] rotor_radius`` by default)."""

ROTOR_KEYS = ("k_eta", "k_m", "tau_m", "rotor_speed_min", "rotor_speed_max")
AERO_KEYS = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_flap", "k_h")

_PARAM_KEYS = {
    "preset",
    "name",
    "rotor",
    "aero",
    "mass",
    "inertia",
    "arm_length",
    "c",
    "frame",
    "rotor_positions",
    "rotor_spin",
    "rotor_limits",
    "com",
}
_MJCF_KEYS = {"mjcf", "body", "keep_fluid", "rotor_limits", "name", "rotor", "aero"}
_G = PAPER_PARAMS.g

# The generated model's visuals scale with the vehicle's size L (largest rotor distance from the
# body origin); these are the template's proportions at L = 0.2 m.
_TEMPLATE_L = 0.2


@dataclass(frozen=True)
class Vehicle:
    """A quadrotor to fly: its parameters and the source of its MuJoCo model.

    Attributes
    ----------
    params : the vehicle's parameters (controller model and analytic plant).
    kind : "preset", "parameters" or "mjcf".
    name : label.
    mjcf_path : the imported model file (``kind == "mjcf"``), else None.
    mjcf_sha256 : hash of that file's contents.
    body : name of the free body in the MuJoCo model.
    keep_fluid : an imported model keeps its fluid forces and contacts (then not cross-validated).
    notices : one-line notices produced while importing (fluid or contacts turned off).
    rotor : the rotor-speed model (``[vehicle.rotor]``): thrust k_eta omega^2, motors omega' =
        (omega_cmd - omega) / tau_m, speed limits; None: the rotors produce the commanded forces
        (eq. 1, the paper's model).
    aero : RotorPy's aerodynamics (``[vehicle.aero]``; needs ``rotor``); None: off.
    preset : the preset the vehicle started from ("" for none): its rotor radius and constants.
    model_base : for a ``[plant]`` that changes only parameters of its scenario's ``[vehicle]``: that
        vehicle, whose MuJoCo model this one's is, with these parameters written in
        (:func:`apply_plant_params`), exactly as a batch or sweep override writes them, so that a
        plant table and the same override simulate bit for bit alike. None: the model is this
        vehicle's own (the paper's file, generated from the parameters, or the imported MJCF).
    """

    params: QuadParams
    kind: str = "preset"
    name: str = "paper"
    mjcf_path: Path | None = None
    mjcf_sha256: str | None = None
    body: str = "quad"
    keep_fluid: bool = False
    notices: tuple[str, ...] = field(default=(), compare=False)
    model_base: Vehicle | None = None
    rotor: RotorModel | None = None
    aero: AeroModel | None = None
    preset: str = ""

    @property
    def is_paper(self) -> bool:
        """The paper's vehicle on ``models/quadrotor.xml`` (the exact, bit-identical path)."""
        return self.kind != "mjcf" and self.params == PAPER_PARAMS and self.rotor is None

    @property
    def has_effects(self) -> bool:
        """Whether the plant has rotor speeds (and maybe aerodynamics): the effects plant runs it."""
        return self.rotor is not None

    @property
    def cross_validated(self) -> bool:
        """False when the MuJoCo model has forces the analytic model lacks (kept fluid / contacts).

        Every other such physics is refused at import (:func:`import_mjcf`), so True means that
        MuJoCo and eqs. (3)-(4) with these parameters agree to integration precision
        (tests/test_vehicle_inputs.py flies both)."""
        return not self.keep_fluid

    def spec(self) -> mujoco.MjSpec:
        """The MjSpec of the simulated model (template, generated or imported)."""
        if self.kind == "mjcf":
            assert self.mjcf_path is not None  # set with kind "mjcf" (import_mjcf)
            spec = _load_spec(self.mjcf_path)
            if self.mjcf_sha256 is not None and _sha256(self.mjcf_path) != self.mjcf_sha256:
                raise ScenarioError(
                    f"vehicle.mjcf: {self.mjcf_path.name} changed since it was imported "
                    "(its numbers were read from the earlier contents); import it again"
                )
            if not self.keep_fluid:
                spec.option.density = 0.0
                spec.option.viscosity = 0.0
                spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
            return spec
        spec = mujoco.MjSpec.from_file(str(model_path()))
        if not self.is_paper:
            generate_spec(self.params, spec)
        return spec

    def build_model(
        self, dt: float, rotor_lag: float = 0.0, general_inertia: bool = False, edit_spec=None
    ) -> mujoco.MjModel:
        """Compiled model at step ``dt`` [s], RK4; ``rotor_lag`` > 0 makes each actuator a first-order
        filter act' = (ctrl - act) / tau_m (MuJoCo ``dyntype="filter"``).

        Every vehicle but the paper's is compiled with a general inertial frame (MuJoCo body
        ``simple = 0``), so that plant overrides may rotate its principal axes (products of inertia);
        the paper's keeps MuJoCo's simple-body path unless ``general_inertia``. A vehicle with a
        :attr:`model_base` is that vehicle's model with this one's parameters written in.
        ``edit_spec(spec)`` is called on the MjSpec before it is compiled (quadfl.sim's rotor-speed
        and aerodynamic plant adds its actuator dynamics and coefficients there).
        """
        if self.model_base is not None:
            general = general_inertia or not self.params.inertia_is_diagonal
            model = self.model_base.build_model(dt, rotor_lag, general_inertia=general, edit_spec=edit_spec)
            if self.params != self.model_base.params:
                apply_plant_params(model, self.params, self.model_base)
            return model
        if self.is_paper and rotor_lag <= 0 and not general_inertia and edit_spec is None:
            from quadfl.model.template import load_model

            return load_model(dt)
        spec = self.spec()
        if general_inertia or not self.is_paper:
            spec.body(self.body).simple = 0
        if rotor_lag > 0:
            for act in spec.actuators:
                act.dyntype = mujoco.mjtDyn.mjDYN_FILTER
                act.dynprm[0] = rotor_lag
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
        if edit_spec is not None:
            edit_spec(spec)
        from quadfl.diagnostics import captured

        err: Exception | None
        with captured() as cap:
            try:
                model = spec.compile()
            except Exception as exc:  # noqa: BLE001 - MuJoCo's ValueError, multi-line
                err = exc
            else:
                err = None
        if err is not None:
            more = f" ({cap.summary()})" if cap.messages else ""
            raise ScenarioError(
                f"vehicle: the MuJoCo model of {self.name} does not compile: {_one_line(err)}{more}"
            ) from None
        model.opt.timestep = dt
        return model

    def metadata(self) -> dict:
        """JSON-ready description for log metadata (numbers, and the MJCF path and hash)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "name": self.name,
            "params": self.params.as_dict(),
            "cross_validated": self.cross_validated,
        }
        if self.kind == "mjcf":
            out.update(mjcf=str(self.mjcf_path), sha256=self.mjcf_sha256, body=self.body, keep_fluid=self.keep_fluid)
        if self.rotor is not None:
            out["rotor"] = {k: getattr(self.rotor, k) for k in ROTOR_KEYS}
        if self.aero is not None:
            out["aero"] = {k: getattr(self.aero, k) for k in AERO_KEYS}
        if self.preset:
            out["preset"] = self.preset
        return out


PAPER_VEHICLE = Vehicle(params=PAPER_PARAMS)
"""Table 1 on ``models/quadrotor.xml``."""


# ---- the [vehicle] table ----------------------------------------------------------------------------


def _key_text(key: str) -> str:
    """A user's key on one line, at most 40 characters (quoted only where it is not plain text)."""
    from quadfl.diagnostics import one_line

    return key if key.isidentifier() and len(key) <= 40 else one_line(repr(key), 40)


def _short(value: Any) -> str:
    """repr of a user's value on one line, at most 80 characters (a 10^5-element list stays short)."""
    from quadfl.diagnostics import one_line

    return one_line(repr(value), 80)


def _number(value: Any, key: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{key}: expected a finite number, got {_short(value)}")
    if positive and value <= 0:
        raise ScenarioError(f"{key}: must be positive, got {_short(value)}")
    _bounded(value, key)
    return float(value)


def _bounded(value: float, key: str) -> None:
    """Refuse a magnitude beyond :data:`~quadfl.model.params.MAX_MAGNITUDE` (before any arithmetic on it)."""
    if abs(value) > MAX_MAGNITUDE:
        raise ScenarioError(
            f"{key}: {float(value)!r} is beyond the {MAX_MAGNITUDE:g} a vehicle's numbers may reach "
            "(1e-3 of MuJoCo's mjMAXVAL, where it declares a simulation diverged)"
        )


def _matrix(value: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
    def bad():
        return ScenarioError(f"{key}: expected {' x '.join(map(str, shape))} finite numbers, got {_short(value)}")

    if not isinstance(value, list):
        raise bad()
    try:
        arr = np.array(value, dtype=object)
    except ValueError:
        raise bad() from None
    if arr.shape != shape:
        raise bad()
    for v in arr.flat:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise bad()
    for v in arr.flat:
        _bounded(v, key)
    return arr.astype(float)


def _limits(value: Any, key: str) -> tuple:
    lim = (
        _matrix(value, key, (2,))
        if isinstance(value, list) and (not value or not isinstance(value[0], list))
        else _matrix(value, key, (4, 2))
    )
    lim = np.broadcast_to(lim, (4, 2))
    if not np.all(lim[:, 0] < lim[:, 1]):
        raise ScenarioError(f"{key}: need f_min < f_max, got {np.asarray(value).tolist()}")
    return tuple(tuple(float(x) for x in row) for row in lim)


def _inertia(value: Any, key: str) -> dict[str, float]:
    if isinstance(value, list) and len(value) == 3 and not any(isinstance(v, list) for v in value):
        d = _matrix(value, key, (3,))
        full = np.diag(d)
    else:
        full = _matrix(value, key, (3, 3))
        if not np.allclose(full, full.T, rtol=0, atol=1e-12 * np.abs(full).max()):
            raise ScenarioError(f"{key}: the 3 x 3 inertia tensor must be symmetric, got {full.tolist()}")
    eig = np.linalg.eigvalsh(full)
    if not eig[0] > 0:
        raise ScenarioError(f"{key}: the inertia tensor must be positive definite (eigenvalues {eig.tolist()})")
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise ScenarioError(f"{key}: principal moments {eig.tolist()} violate I1 + I2 >= I3 (not a rigid body)")
    return {
        "Ixx": full[0, 0],
        "Iyy": full[1, 1],
        "Izz": full[2, 2],
        "Ixy": full[0, 1],
        "Ixz": full[0, 2],
        "Iyz": full[1, 2],
    }


MAX_NAME = 80
"""Characters of a vehicle's name (it is printed in summaries, labels and file metadata)."""


def _vehicle_name(value: Any, key: str) -> str:
    """A vehicle name: a non-empty one-line string of at most :data:`MAX_NAME` characters."""
    if not isinstance(value, str) or not value.strip() or len(value) > MAX_NAME or not value.isprintable():
        raise ScenarioError(
            f"{key}: expected a name (printable text of 1 to {MAX_NAME} characters), got {_short(value)}"
        )
    return value


def parse_vehicle(value: Any, base_dir: Path | None = None, key: str = "vehicle") -> Vehicle:
    """Validate a ``[vehicle]`` (or ``[plant]``) table; one-line :class:`ScenarioError` naming the key.

    Its optional sub-tables ``[vehicle.rotor]`` and ``[vehicle.aero]`` switch on the rotor-speed
    model and RotorPy's aerodynamics (:func:`parse_effects`)."""
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {_short(value)}")
    if "rotor" in value or "aero" in value:
        inner = {k: v for k, v in value.items() if k not in ("rotor", "aero")}
        plain = parse_vehicle(inner, base_dir, key)
        preset = inner.get("preset", "") if isinstance(inner.get("preset"), str) else ""
        rotor, aero = parse_effects(value.get("rotor"), value.get("aero"), preset, key)
        return with_effects(plain, rotor, aero, key, explicit_c="c" in inner)
    if "name" in value:
        _vehicle_name(value["name"], f"{key}.name")
    if "mjcf" in value:
        unknown = set(value) - _MJCF_KEYS
        if unknown:
            bad = sorted(unknown)[0]
            hint = (
                did_you_mean(bad, _MJCF_KEYS, "keys with mjcf")
                if bad not in _PARAM_KEYS
                else f"parameters come from the MJCF itself; valid keys with mjcf: {', '.join(sorted(_MJCF_KEYS))}"
            )
            raise ScenarioError(f"{key}.{_key_text(bad)}: not allowed with {_mjcf_key(key)}; {hint}")
        path = value["mjcf"]
        if not isinstance(path, str) or not path:
            raise ScenarioError(f"{_mjcf_key(key)}: expected a path string, got {_short(path)}")
        full = Path(path) if Path(path).is_absolute() or base_dir is None else Path(base_dir) / path
        body = value.get("body")
        if body is not None and (not isinstance(body, str) or not body):
            raise ScenarioError(f"{key}.body: expected a body name, got {_short(body)}")
        keep = value.get("keep_fluid", False)
        if not isinstance(keep, bool):
            raise ScenarioError(f"{key}.keep_fluid: expected true or false, got {_short(keep)}")
        vehicle = import_mjcf(full, body=body, keep_fluid=keep, key=key)
        changes: dict[str, Any] = {}
        if "rotor_limits" in value:
            changes["rotor_limits"] = _limits(value["rotor_limits"], f"{key}.rotor_limits")
        if "name" in value:
            changes["name"] = str(value["name"])
        if changes:
            vehicle = replace(
                vehicle, params=replace(vehicle.params, **changes), name=changes.get("name", vehicle.name)
            )
        return vehicle
    unknown = set(value) - _PARAM_KEYS
    if unknown:
        bad = sorted(unknown)[0]
        raise ScenarioError(f"{key}.{_key_text(bad)}: unknown key; {did_you_mean(bad, _PARAM_KEYS | {'mjcf'}, 'keys')}")
    table = dict(value)
    kind = "parameters"
    preset = ""
    if "preset" in table:
        name = table.pop("preset")
        if not isinstance(name, str) or name not in PRESETS:
            raise ScenarioError(f"{key}.preset: unknown preset {_short(name)}; choose one of {', '.join(PRESETS)}")
        base = dict(PRESETS[name])
        if name == "paper" and not table:
            return PAPER_VEHICLE
        base.setdefault("name", name)
        base.update(table)
        table = base
        kind = "preset" if not value.keys() - {"preset"} else "parameters"
        preset = name
    elif "mass" not in table:
        raise ScenarioError(f"{key}.mass: missing key (or give {key}.preset or {_mjcf_key(key)})")
    return Vehicle(
        params=_params_from_table(table, key, PAPER_PARAMS if "preset" in value else None),
        kind=kind,
        name=str(table.get("name", "custom")),
        preset=preset,
    )


def _effect_numbers(table: Any, keys: tuple[str, ...], key: str) -> dict[str, float]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{key}: expected a table, got {_short(table)}")
    unknown = sorted(set(table) - set(keys))
    if unknown:
        raise ScenarioError(f"{key}.{_key_text(unknown[0])}: unknown key; {did_you_mean(unknown[0], keys, 'keys')}")
    out = {}
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ScenarioError(f"{key}.{k}: expected a finite number, got {_short(v)}")
        try:  # the rotor and aerodynamic models' own bounds (a 10**400 integer, 1e-320, 1e308: one line)
            out[k] = check_constant(k, v)
        except VehicleError as exc:
            raise ScenarioError(f"{key}.{exc}") from None
    return out


def parse_effects(
    rotor_table: Any, aero_table: Any, preset: str, key: str = "vehicle"
) -> tuple[RotorModel | None, AeroModel | None]:
    """The ``[vehicle.rotor]`` and ``[vehicle.aero]`` tables (either may be None: absent).

    A present table switches its effect on; the keys it leaves out take the preset's constants
    (:data:`PRESET_ROTORS`, :data:`PRESET_AERO`), so an empty table is the preset's model. Without a
    preset (or for the paper's, which has no rotor model) the rotor table must give every key, and
    an aero key left out is 0 (its term off). Aerodynamics need rotor speeds: an ``[aero]`` table
    without ``[rotor]`` takes the preset's rotor constants."""
    rotor = aero = None
    if aero_table is not None and rotor_table is None:
        rotor_table = {}
        if preset not in PRESET_ROTORS:
            raise ScenarioError(
                f"{key}.aero: the aerodynamics need rotor speeds; add [{key}.rotor] with "
                f"{', '.join(ROTOR_KEYS)} (no preset constants for {preset or 'a vehicle without a preset'!r})"
            )
    if rotor_table is not None:
        given = _effect_numbers(rotor_table, ROTOR_KEYS, f"{key}.rotor")
        base = PRESET_ROTORS.get(preset)
        if base is None:
            missing = [k for k in ROTOR_KEYS if k not in given]
            if missing:
                why = "the paper gives no rotor model" if preset == "paper" else "no preset to take it from"
                raise ScenarioError(f"{key}.rotor.{missing[0]}: missing key ({why}; give {', '.join(ROTOR_KEYS)})")
            kw = given
        else:
            kw = {k: given.get(k, getattr(base, k)) for k in ROTOR_KEYS}
        try:
            rotor = RotorModel(**kw)
        except VehicleError as exc:
            raise ScenarioError(f"{key}.rotor.{exc}") from None
    if aero_table is not None:
        given = _effect_numbers(aero_table, AERO_KEYS, f"{key}.aero")
        base_aero = PRESET_AERO.get(preset, AeroModel())
        try:
            aero = AeroModel(**{k: given.get(k, getattr(base_aero, k)) for k in AERO_KEYS})
        except VehicleError as exc:
            raise ScenarioError(f"{key}.aero.{exc}") from None
    return rotor, aero


def with_effects(
    vehicle: Vehicle, rotor: RotorModel | None, aero: AeroModel | None, key: str = "vehicle", explicit_c: bool = False
) -> Vehicle:
    """``vehicle`` with a rotor model and aerodynamics; c = k_m / k_eta has one home, the rotor's:
    the vehicle's yaw coefficient becomes it (an explicit ``c`` that disagrees is refused)."""
    if rotor is None:
        return replace(vehicle, aero=aero)
    params = vehicle.params
    c = rotor.yaw_factor
    if abs(params.c - c) > 1e-9 * max(abs(c), abs(params.c)):
        if explicit_c or vehicle.kind == "mjcf":
            where = "the MJCF's yaw gears give" if vehicle.kind == "mjcf" else f"{key}.c ="
            raise ScenarioError(
                f"{key}.rotor.k_m: k_m / k_eta = {c:.6g} m, but {where} {params.c:.6g} m; the reaction "
                "torque per unit thrust has one value (leave c out, or make them agree)"
            )
        try:
            params = replace(params, c=c)
        except VehicleError as exc:
            raise ScenarioError(f"{key}.rotor.k_m: k_m / k_eta = {c:.6g} m gives {exc}") from None
    return replace(vehicle, params=params, rotor=rotor, aero=aero)


def _params_from_table(table: dict, key: str, defaults: QuadParams | None) -> QuadParams:
    base = defaults or PAPER_PARAMS
    kw: dict[str, Any] = {"name": str(table.get("name", "custom"))}
    kw["mass"] = _number(table.get("mass", base.mass), f"{key}.mass")
    if "inertia" in table:
        kw.update(_inertia(table["inertia"], f"{key}.inertia"))
    elif defaults is None:
        raise ScenarioError(f"{key}.inertia: missing key ([Ixx, Iyy, Izz] or a 3 x 3 tensor, kg m^2)")
    kw["c"] = _number(table.get("c", base.c), f"{key}.c")
    frame = table.get("frame", "custom" if "rotor_positions" in table else "plus")
    if frame not in FRAMES[:2] and not (frame == "custom" and "rotor_positions" in table):
        raise ScenarioError(f'{key}.frame: expected "plus" or "x" (or give rotor_positions), got {_short(frame)}')
    kw["frame"] = frame
    if "rotor_positions" in table:
        pos = _matrix(table["rotor_positions"], f"{key}.rotor_positions", (4, 3))
        if "arm_length" in table:
            raise ScenarioError(f"{key}.arm_length: give arm_length (with frame) or rotor_positions, not both")
        kw["rotor_positions_B"] = tuple(tuple(row) for row in pos.tolist())
        kw["frame"] = "custom"
        kw["arm_length"] = float(np.max(np.hypot(pos[:, 0], pos[:, 1]))) or 1.0
    else:
        kw["arm_length"] = _number(table.get("arm_length", base.arm_length), f"{key}.arm_length")
    if "rotor_spin" in table:
        spin = _matrix(table["rotor_spin"], f"{key}.rotor_spin", (4,))
        if not np.all(np.abs(spin) == 1):
            raise ScenarioError(
                f"{key}.rotor_spin: expected four values of +1 or -1, got {_short(table['rotor_spin'])}"
            )
        kw["rotor_spin"] = tuple(spin.tolist())
    if "com" in table:
        kw["com_B"] = tuple(_matrix(table["com"], f"{key}.com", (3,)).tolist())
    if "rotor_limits" in table:
        kw["rotor_limits"] = _limits(table["rotor_limits"], f"{key}.rotor_limits")
    kw["g"] = base.g
    try:
        params = QuadParams(**kw)
    except VehicleError as exc:
        if exc.key == "allocation":
            raise ScenarioError(f"{key}: {_singular_message(kw)}") from None
        field_key = _TABLE_KEYS.get(exc.key, exc.key)
        raise ScenarioError(f"{key}.{field_key}{str(exc)[len(exc.key) :]}") from None
    _check_generated_size(params, key)
    return params


_TABLE_KEYS = {
    "Ixx": "inertia",
    "Iyy": "inertia",
    "Izz": "inertia",
    "Ixy": "inertia",
    "Ixz": "inertia",
    "Iyz": "inertia",
    "rotor_positions_B": "rotor_positions",
    "com_B": "com",
    "g": "g (gravity)",
}
"""QuadParams fields -> the [vehicle] table's keys (for error lines)."""

MIN_GENERATED_SIZE = 1e-4
"""Smallest size [m] (largest rotor distance from the body origin in the xy plane) of a generated
model: its visual geoms scale with the size, and MuJoCo refuses geoms shorter than about 1e-6 m
(``fromto points too close``); 0.1 mm is two decades below the smallest rotorcraft (about 1 cm)."""


def _check_generated_size(params: QuadParams, key: str) -> None:
    size = float(np.max(np.linalg.norm(params.rotor_positions[:, :2], axis=1)))
    if size < MIN_GENERATED_SIZE:
        which = "rotor_positions" if params.rotor_positions_B is not None else "arm_length"
        raise ScenarioError(
            f"{key}.{which}: the rotors are at most {size:.3g} m from the body origin; a generated "
            f"model needs at least {MIN_GENERATED_SIZE:g} m"
        )


def _singular_message(kw: dict) -> str:
    """The rank-deficiency line for the rotor geometry of ``QuadParams`` keywords."""
    if "rotor_positions_B" in kw:
        positions = np.asarray(kw["rotor_positions_B"], float)
    else:
        positions = kw["arm_length"] * (X_DIRECTIONS if kw.get("frame") == "x" else PLUS_DIRECTIONS)
    spin = np.asarray(kw.get("rotor_spin", PAPER_PARAMS.rotor_spin), float)
    B = allocation_from_rotors(positions, spin, kw["c"], np.asarray(kw.get("com_B", (0.0, 0.0, 0.0)), float))
    return describe_rank_deficiency(B)


def describe_rank_deficiency(B: np.ndarray) -> str:
    """One line: B's rank and the combination of (u, tau_x, tau_y, tau_z) that no command can change."""
    U, s, _ = np.linalg.svd(B)
    tol = s[0] * 1e-9
    rank = int(np.sum(s > tol))
    if rank == 4:
        return f"the allocation B is ill-conditioned (condition number {s[0] / s[-1]:.3g})"
    # Left null space: n . (u, tau) = 0 for every command: those components are tied together.
    parts = []
    for n in U[:, rank:].T:
        n = n / np.abs(n).max()
        terms = [f"{v:+.3g} {name}" for v, name in zip(n, ("u", "tau_x", "tau_y", "tau_z")) if abs(v) > 1e-9]
        parts.append(" ".join(terms) + " = 0")
    tied = [name for name, v in zip(("u", "tau_x", "tau_y", "tau_z"), np.abs(U[:, rank:]).max(axis=1)) if v > 1e-9]
    return (
        f"the allocation B has rank {rank} < 4: {', '.join(tied)} cannot be commanded independently "
        f"({'; '.join(parts)} for every command)"
    )


# ---- generated models -------------------------------------------------------------------------------


def principal_inertia(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(principal moments (3,), quaternion w, x, y, z of the principal axes in the body frame) of a
    body-frame tensor (3, 3), as MuJoCo's ``body_inertia`` / ``body_iquat`` hold it; a diagonal tensor
    gives its diagonal and the identity quaternion exactly."""
    I = np.asarray(inertia, float)
    if np.count_nonzero(I - np.diag(np.diag(I))) == 0:
        return np.diag(I).copy(), np.array([1.0, 0.0, 0.0, 0.0])
    w, V = np.linalg.eigh(I)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, V.flatten())
    return w, q


def set_body_inertia(body, inertia: np.ndarray) -> None:
    """Write a full inertia tensor (3, 3) into an MjSpec body as principal moments and axes."""
    body.inertia, body.iquat = principal_inertia(inertia)


def generate_spec(params: QuadParams, spec: mujoco.MjSpec | None = None) -> mujoco.MjSpec:
    """``models/quadrotor.xml`` (or ``spec``, a copy of it) rebuilt for ``params``.

    The free body keeps its name ``quad``; its inertial is (mass, COM ``com_B``, the full tensor
    as principal moments and axes); sites ``thrust1..4`` sit at the rotor positions with thrust along
    body z; each actuator's yaw gear is spin_i c; arms, rotor discs, hub and nose are redrawn to the
    vehicle's size. A vehicle with an explicit allocation B has no rotor geometry and is refused.
    """
    if params.allocation_B is not None:
        raise ScenarioError(
            "vehicle: a vehicle with an explicit allocation B comes from its own MJCF; it cannot be "
            "generated (give vehicle.mjcf)"
        )
    spec = mujoco.MjSpec.from_file(str(model_path())) if spec is None else spec
    body = spec.body("quad")
    body.mass = params.mass
    body.ipos = params.com.copy()
    set_body_inertia(body, params.inertia)
    pos = params.rotor_positions
    size = float(np.max(np.linalg.norm(pos[:, :2], axis=1)))
    k = size / _TEMPLATE_L
    for name in ("arm_x", "arm_y"):
        spec.delete(spec.geom(name))
    for i in range(4):
        r = pos[i]
        spec.site(f"thrust{i + 1}").pos = r.copy()
        spec.actuator(f"rotor{i + 1}").gear[5] = params.rotor_spin[i] * params.c
        disc = spec.geom(f"rotor{i + 1}")
        disc.pos = r + np.array([0.0, 0.0, 0.1 * size])
        disc.size = [0.4 * size, 0.02 * size, 0.0]
        if np.linalg.norm(r) > 0.01 * size:  # an arm to each rotor not at the centre (MuJoCo refuses a null fromto)
            body.add_geom(
                default=spec.find_default("visual"),
                name=f"arm{i + 1}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=[0.0, 0.0, 0.0, *r.tolist()],
                size=[0.06 * size, 0.0, 0.0],
                material="arm",
            )
    hub = spec.geom("hub")
    hub.size = [0.3 * size, 0.3 * size, 0.125 * size]
    nose = spec.geom("nose")
    nose.fromto = [0.3 * size, 0.0, 0.15 * size, 1.4 * size, 0.0, 0.15 * size]
    nose.size = [0.075 * size, 0.0, 0.0]
    spec.site("imu").pos = params.com.copy()
    cam = spec.camera("track")
    cam.pos = np.asarray(cam.pos) * max(k, 0.05)
    spec.key("hover").ctrl = params.hover_forces.copy()
    return spec


# ---- imported models --------------------------------------------------------------------------------


# Bounds on a user's MJCF, checked on the XML before MuJoCo parses or compiles it: MuJoCo expands
# <replicate> (and <composite>/<flexcomp> counts) while compiling, so 30,000 copies, or 1000 x 1000
# nested, compile for minutes and can exhaust memory; <size memory>, <numeric size>, textures and
# height fields allocate what they ask for. A quadrotor model has tens of elements (Menagerie's
# largest robots a few thousand), so these limits refuse only what no vehicle needs.
MAX_MJCF_BYTES = 8 * 2**20
"""Largest MJCF file (each, includes too) [bytes]."""
MAX_MJCF_ELEMENTS = 10_000
"""Largest number of XML elements after expanding replicate counts and includes."""
MAX_MJCF_DEPTH = 100
"""Deepest element nesting."""
MAX_MJCF_INCLUDES = 100
"""Most <include> / <model> files."""
MAX_ASSET_BYTES = 32 * 2**20
"""Largest total size of the files a model references (meshes, textures, height fields) [bytes]:
the convex hulls of 28 MiB of random STL triangles take 4 s to compile (Menagerie's drone meshes are
a few MiB)."""
MAX_GRID = 2**24
"""Largest texture (width x height) or height field (nrow x ncol) [samples]."""
MAX_MEMORY_BYTES = 2**30
"""Largest ``<size memory=...>`` arena [bytes]."""
MAX_SIZE_COUNT = 10**6
"""Largest other ``<size>`` count (nuserdata, nuser_body, nkey, ...) and ``<numeric size>``."""

_MEMORY_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40, "P": 2**50, "E": 2**60}


def _count(text: str | None) -> float:
    """Product of the integers in a count attribute ("30000", "10 10 1"); 1 when absent or unreadable
    (MuJoCo then reports the attribute itself)."""
    if not text:
        return 1.0
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        return 1.0
    values = [v for v in values if not math.isnan(v)]  # MuJoCo refuses those itself
    return float(np.prod([max(v, 1.0) for v in values])) if values else 1.0


def _number_attr(text: str | None) -> float:
    try:
        return float(text) if text is not None else 0.0
    except ValueError:
        return 0.0


def check_mjcf_size(path: Path, key: str = "vehicle") -> None:
    """Refuse (one-line :class:`ScenarioError` naming the element) an MJCF whose expanded size is
    beyond the bounds above, before MuJoCo parses it: file sizes, element count with replicate,
    composite and flexcomp counts multiplied out and includes followed, nesting depth, the memory it
    asks for, and the size of the files it references."""
    import xml.etree.ElementTree as ET

    main = Path(path)
    total = [0.0]
    asset_bytes = [0]
    files_seen: list[Path] = []
    models: dict[str, Path] = {}  # <model name file> assets (MuJoCo's attach)
    attach: dict[str, float] = {}  # model name -> expanded number of <attach> uses

    def refuse(where: Path, detail: str) -> ScenarioError:
        return ScenarioError(f"{_mjcf_key(key)}: {where.name}: {detail}")

    def resolve(name: str, here: Path, *dirs: str) -> Path | None:
        for base in (here.parent, main.parent):
            for sub in (*dirs, ""):
                candidate = (base / sub / name) if sub else base / name
                if candidate.is_file():
                    return candidate
        return None

    def scan(file: Path, multiplier: float, depth0: int, ancestors: tuple[Path, ...] = ()) -> None:
        if len(files_seen) > MAX_MJCF_INCLUDES:
            raise refuse(main, f"more than {MAX_MJCF_INCLUDES} included files")
        files_seen.append(file)
        try:
            size = file.stat().st_size
        except OSError as exc:
            raise refuse(main, f"cannot read {str(file)!r}: {exc.strerror}") from None
        if size > MAX_MJCF_BYTES:
            raise refuse(file, f"{size} bytes; an MJCF file may have at most {MAX_MJCF_BYTES} (quadfl's bound)")
        stack = [multiplier]
        chain = [""]  # the replicate / composite / flexcomp counts enclosing each level
        depth = depth0
        compiler: dict[str, str] = {}
        try:
            with open(file, "rb") as stream:  # closed also when a bound is hit mid-file
                for event, elem in ET.iterparse(stream, events=("start", "end")):
                    tag = elem.tag if isinstance(elem.tag, str) else ""
                    if event == "end":
                        stack.pop()
                        chain.pop()
                        depth -= 1
                        elem.clear()
                        continue
                    depth += 1
                    if depth > MAX_MJCF_DEPTH:
                        raise refuse(
                            file, f"<{tag}> is nested {depth} deep; at most {MAX_MJCF_DEPTH} levels (quadfl's bound)"
                        )
                    mult, where = stack[-1], chain[-1]
                    if tag in ("replicate", "composite", "flexcomp"):
                        mult *= _count(elem.get("count"))
                        where = (where + " in " if where else "") + f'<{tag} count="{elem.get("count")}">'
                    total[0] += stack[-1]
                    stack.append(mult)
                    chain.append(where)
                    if total[0] > MAX_MJCF_ELEMENTS:
                        what = where or f"<{tag}>"
                        raise refuse(
                            file,
                            f"{what} expands the model beyond {MAX_MJCF_ELEMENTS} elements "
                            f"({int(min(stack[-2], 1e18))} copies of <{tag}>); quadfl's bound on a model's size",
                        )
                    if tag == "compiler":
                        compiler.update(elem.attrib)
                    elif tag == "size":
                        for attr, text in elem.attrib.items():
                            if attr == "memory":
                                digits = text.strip().upper().rstrip("B")
                                unit = digits[-1:] if digits[-1:] in _MEMORY_UNITS else ""
                                amount = _number_attr(digits[: len(digits) - len(unit)]) * _MEMORY_UNITS[unit]
                                if amount > MAX_MEMORY_BYTES:
                                    raise refuse(
                                        file, f'<size memory="{text}"> asks for more than {MAX_MEMORY_BYTES} bytes'
                                    )
                            elif _number_attr(text) > MAX_SIZE_COUNT:
                                raise refuse(file, f'<size {attr}="{text}"> is beyond {MAX_SIZE_COUNT}')
                    elif tag == "numeric" and _number_attr(elem.get("size")) > MAX_SIZE_COUNT:
                        raise refuse(file, f'<numeric size="{elem.get("size")}"> is beyond {MAX_SIZE_COUNT}')
                    elif (
                        tag == "texture"
                        and _number_attr(elem.get("width")) * _number_attr(elem.get("height")) > MAX_GRID
                    ):
                        raise refuse(
                            file,
                            f'<texture width="{elem.get("width")}" height="{elem.get("height")}"> is '
                            f"beyond {MAX_GRID} texels",
                        )
                    elif tag == "hfield" and _number_attr(elem.get("nrow")) * _number_attr(elem.get("ncol")) > MAX_GRID:
                        raise refuse(
                            file,
                            f'<hfield nrow="{elem.get("nrow")}" ncol="{elem.get("ncol")}"> is beyond '
                            f"{MAX_GRID} samples",
                        )
                    name = elem.get("file")
                    if tag == "include" and name:
                        inc = resolve(name, file)
                        if inc is None:
                            continue  # MuJoCo reports the missing file
                        if inc.resolve() in {f.resolve() for f in (*ancestors, file)}:
                            raise refuse(file, f'<include file="{name}"> includes itself')
                        scan(inc, mult, depth, (*ancestors, file))
                    elif tag == "model" and name:
                        models[elem.get("name") or Path(name).stem] = resolve(name, file) or file
                    elif tag == "attach" and elem.get("model"):
                        attach[elem.get("model")] = attach.get(elem.get("model"), 0.0) + mult
                    else:  # mesh, texture (file, fileright, ...), hfield, skin: files read while compiling
                        for attr, ref_name in elem.attrib.items():
                            if not attr.startswith("file") or not ref_name:
                                continue
                            ref = resolve(
                                ref_name,
                                file,
                                compiler.get("assetdir", ""),
                                compiler.get("meshdir", ""),
                                compiler.get("texturedir", ""),
                            )
                            if ref is not None:
                                try:
                                    asset_bytes[0] += ref.stat().st_size
                                except OSError:
                                    continue  # MuJoCo reports an unreadable file
                                if asset_bytes[0] > MAX_ASSET_BYTES:
                                    raise refuse(
                                        file,
                                        f'the files it references (<{tag} {attr}="{ref_name}">...) '
                                        f"exceed {MAX_ASSET_BYTES} bytes in all",
                                    )
        except ET.ParseError as exc:
            raise refuse(file, f"not well-formed XML ({exc})") from None
        except RecursionError:
            raise refuse(file, "includes nested too deep") from None
        except OSError as exc:
            raise refuse(file, f"cannot read it: {exc.strerror}") from None

    scan(main, 1.0, 0)
    for name, file in models.items():
        if name in attach and file is not None and file not in files_seen:
            scan(file, attach[name], 0)


def _load_spec(path: Path, key: str = "vehicle", notes: list[str] | None = None) -> mujoco.MjSpec:
    """MjSpec of a user's MJCF, size-checked first; MuJoCo's warnings folded into the error line
    (a NaN in the file is refused), others appended to ``notes``."""
    from quadfl.diagnostics import captured

    check_mjcf_size(path, key)
    err: Exception | None
    with captured() as cap:
        try:
            spec = mujoco.MjSpec.from_file(str(path))
        except Exception as exc:  # noqa: BLE001 - MuJoCo raises ValueError with a multi-line text
            err = exc
        else:
            err = None
    if err is not None:
        more = f" ({cap.summary()})" if cap.messages else ""
        raise ScenarioError(f"{_mjcf_key(key)}: cannot load {str(path)!r}: {_one_line(err)}{more}") from None
    nan = [m for m in cap.messages if "'nan'" in m.lower()]
    if nan:
        # Not fatal to MuJoCo ("XML contains a 'NaN'"), but a NaN in a model is a mistake that would
        # only surface later as a diverged run or a failed decomposition.
        raise ScenarioError(f"{_mjcf_key(key)}: {path.name}: {nan[0]}; give finite numbers")
    if notes is not None:
        notes.extend(f"{path.name}: {m}" for m in cap.messages)
    return spec


def _compile(spec: mujoco.MjSpec, path: Path, key: str) -> tuple[mujoco.MjModel, list[str]]:
    """Compile a user's spec; MuJoCo's errors and warnings as one line, warnings kept as notices."""
    from quadfl.diagnostics import captured

    err: Exception | None
    with captured() as cap:
        try:
            model = spec.compile()
        except Exception as exc:  # noqa: BLE001
            err = exc
        else:
            err = None
    if err is not None:
        more = f" ({cap.summary()})" if cap.messages else ""
        raise ScenarioError(f"{_mjcf_key(key)}: {path.name} does not compile: {_one_line(err)}{more}") from None
    return model, list(cap.messages)


def _mjcf_key(key: str) -> str:
    """What an MJCF error line names: ``vehicle.mjcf`` for a table, the option (``--vehicle``) itself."""
    return key if key.startswith("-") else f"{key}.mjcf"


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _one_line(exc: object) -> str:
    return " ".join(str(exc).split())[:300]


def _subtree(model: mujoco.MjModel, root: int) -> list[int]:
    out = []
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.append(b)
    return out


def _name(model: mujoco.MjModel, obj, i: int, kind: str) -> str:
    """``kind 'name'`` of element ``i`` (``kind '#i'`` when unnamed), for error lines."""
    return f"{kind} {mujoco.mj_id2name(model, obj, i) or f'#{i}'!r}"


def _check_finite(model: mujoco.MjModel, subtree: list[int], path: Path, key: str) -> None:
    """Refuse a NaN, inf or beyond-bound number in the vehicle's bodies, sites and actuators, naming
    the element (such numbers otherwise reach the inertia sum and B's SVD as NaN)."""

    def check(values, what: str, bound: float = MAX_MAGNITUDE) -> None:
        v = np.asarray(values, float)
        if not np.all(np.isfinite(v)):
            raise ScenarioError(f"{_mjcf_key(key)}: {path.name}: {what} is not finite ({v.tolist()})")
        if np.abs(v).max(initial=0.0) > bound:
            raise ScenarioError(
                f"{_mjcf_key(key)}: {path.name}: {what} has magnitude {np.abs(v).max():.4g}, beyond the "
                f"{bound:g} a vehicle's numbers may reach (1e-3 of MuJoCo's mjMAXVAL)"
            )

    B, S, A = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_ACTUATOR
    for b in subtree:
        name = _name(model, B, b, "body")
        check(model.body_pos[b] if b != subtree[0] else [0.0], f"{name} pos")
        check(model.body_quat[b], f"{name} quat")
        check(model.body_ipos[b], f"{name} inertial pos")
        check(model.body_iquat[b], f"{name} inertial quat")
        check(model.body_mass[b : b + 1], f"{name} mass")
        check(model.body_inertia[b], f"{name} inertia")
    for i in range(model.nsite):
        if int(model.site_bodyid[i]) in subtree:
            check(model.site_pos[i], f"{_name(model, S, i, 'site')} pos")
            check(model.site_quat[i], f"{_name(model, S, i, 'site')} quat")
    for i in range(model.nu):
        name = _name(model, A, i, "actuator")
        check(model.actuator_gear[i, :6], f"{name} gear")
        check(model.actuator_gainprm[i, :1], f"{name} gain")
        check(model.actuator_gear[i, :6] * model.actuator_gainprm[i, 0], f"{name} gain x gear")
        for field_name in ("ctrlrange", "forcerange"):
            if np.any(np.isnan(getattr(model, f"actuator_{field_name}")[i])):
                raise ScenarioError(f"{_mjcf_key(key)}: {path.name}: {name} {field_name} is NaN")


def _refuse_unmodelled_physics(model: mujoco.MjModel, root: int, subtree: list[int], path: Path, key: str) -> None:
    """Refuse what MuJoCo would simulate but eqs. (3)-(4) lack, so that an accepted model is the free
    rigid body under the actuator wrench B f and gravity that the analytic plant and the controller
    assume (its cross-validation then holds: tests/test_vehicle_inputs.py flies both). Fluid forces
    and contacts are the exception: they are turned off for the cross-validated plant, or kept (then
    not cross-validated) with ``keep_fluid``."""
    where = f"{_mjcf_key(key)}: {path.name}"
    fix = "the analytic plant (and the paper's law) has no such physics; remove it"
    for count, what in (
        (model.neq, "equality constraint(s) (<equality>)"),
        (model.ntendon, "tendon(s)"),
        (model.nflex, "flex object(s)"),
        (model.nplugin, "engine plugin(s)"),
    ):
        if count:
            raise ScenarioError(f"{where} has {count} {what}; {fix}")
    for i in range(model.nu):
        if model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_SITE and model.actuator_trnid[i, 1] >= 0:
            name = _name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i, "actuator")
            raise ScenarioError(
                f"{where}: {name} has a refsite (a Cartesian transmission); quadfl reads rotors and "
                "body moments from plain site actuators, force and moment in the site frame"
            )
    for b in subtree:
        if model.body_gravcomp[b] != 0:
            raise ScenarioError(
                f"{where}: {_name(model, mujoco.mjtObj.mjOBJ_BODY, b, 'body')} has gravcomp = "
                f"{model.body_gravcomp[b]:g}; {fix}"
            )
    jnt = int(np.flatnonzero(model.jnt_bodyid == root)[0])
    dofs = slice(int(model.jnt_dofadr[jnt]), int(model.jnt_dofadr[jnt]) + 6)
    for field_name in ("damping", "armature", "frictionloss"):
        values = getattr(model, f"dof_{field_name}")[dofs]
        if np.any(values != 0):
            raise ScenarioError(f"{where}: the free joint has {field_name} {values.tolist()}; {fix}")
    if model.jnt_stiffness[jnt] != 0:
        raise ScenarioError(f"{where}: the free joint has stiffness {model.jnt_stiffness[jnt]:g}; {fix}")
    off = model.opt.disableflags
    for flag, what in (
        (mujoco.mjtDisableBit.mjDSBL_GRAVITY, "gravity"),
        (mujoco.mjtDisableBit.mjDSBL_ACTUATION, "actuation"),
    ):
        if off & flag:
            raise ScenarioError(
                f'{where}: <option><flag {what}="disable"/> switches {what} off; the analytic plant has {what}'
            )
    sleep = getattr(mujoco.mjtEnableBit, "mjENBL_SLEEP", 0)
    if model.opt.enableflags & sleep:
        raise ScenarioError(
            f'{where}: <option><flag sleep="enable"/> lets MuJoCo freeze a body at rest; the '
            "analytic plant integrates the vehicle at every step"
        )


def import_mjcf(path: Path | str, body: str | None = None, keep_fluid: bool = False, key: str = "vehicle") -> Vehicle:
    """Read a user's MJCF: subtree mass, COM, full inertia about the COM (body frame) and B.

    Refuses (one-line :class:`ScenarioError`) a model beyond the size bounds (:func:`check_mjcf_size`,
    before MuJoCo parses it), one with a NaN, inf or beyond-bound number in the vehicle's bodies,
    sites, actuators or gravity (naming the element), without exactly one free body, with other
    joints, without exactly four actuators, with an actuator that is not a plain site transmission
    (fixed gain, no bias, no dynamics, no refsite) on the vehicle, whose force is off the body z
    axis, or whose B is singular or ill-conditioned (naming the rank and the torques that are tied);
    and every element whose physics eqs. (3)-(4) lack (:func:`_refuse_unmodelled_physics`:
    equalities, tendons, flex, plugins, gravity compensation, free-joint damping, armature,
    friction or stiffness, gravity or actuation switched off, sleep), so that an accepted model is
    cross-validated. A limited ``ctrlrange`` (and ``forcerange`` / gain) becomes the vehicle's
    actuator limits. Fluid forces and contacts are turned off for the simulated plant (with a
    notice) unless ``keep_fluid``. MuJoCo's warnings never reach stderr: they are folded into the
    error line, or become notices when the model is accepted.
    """
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{_mjcf_key(key)}: no such file {str(path)!r}")
    notes: list[str] = []
    spec = _load_spec(path, key, notes)  # size-checked first (check_mjcf_size)
    raw = path.read_bytes()
    model, compile_notes = _compile(spec, path, key)
    notes.extend(f"{path.name}: {m}" for m in compile_notes)
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1:
        raise ScenarioError(
            f"{_mjcf_key(key)}: {path.name} has {len(free)} free bodies; quadfl needs exactly one (the vehicle)"
        )
    root = int(model.jnt_bodyid[free[0]])
    root_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root)
    if not root_name:
        raise ScenarioError(
            f'{_mjcf_key(key)}: {path.name}: the free body has no name; name it (<body name="...">) '
            "so that quadfl can find it"
        )
    if body is not None and body != root_name:
        raise ScenarioError(f"{key}.body: {body!r} is not the model's free body (that is {root_name!r})")
    if model.njnt != 1:
        raise ScenarioError(
            f"{_mjcf_key(key)}: {path.name} has {model.njnt - 1} joint(s) besides the free joint; "
            "the vehicle must be one rigid body (weld child bodies)"
        )
    if model.nu != 4:
        raise ScenarioError(
            f"{_mjcf_key(key)}: {path.name} has {model.nu} actuators; the allocation B must be 4 x 4 "
            "(four rotors, or a body thrust and three body moments)"
        )
    if not np.all(np.isfinite(model.opt.gravity)):
        raise ScenarioError(f"{_mjcf_key(key)}: {path.name}: gravity {model.opt.gravity.tolist()} is not finite")
    g = -float(model.opt.gravity[2])
    if not g > 0 or np.any(model.opt.gravity[:2] != 0):
        raise ScenarioError(f"{_mjcf_key(key)}: gravity {model.opt.gravity.tolist()} is not along world -z")
    subtree = _subtree(model, root)
    _check_finite(model, subtree, path, key)
    _refuse_unmodelled_physics(model, root, subtree, path, key)
    data = mujoco.MjData(model)
    data.qpos[:] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # body frame = world frame
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mass = float(model.body_subtreemass[root])
    com = data.subtree_com[root].copy()
    inertia = np.zeros((3, 3))
    for b in subtree:
        R = data.ximat[b].reshape(3, 3)
        r = data.xipos[b] - com
        inertia += R @ np.diag(model.body_inertia[b]) @ R.T + model.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    inertia = 0.5 * (inertia + inertia.T)
    if not mass > 0:
        raise ScenarioError(f"{_mjcf_key(key)}: the vehicle's mass is {mass:g} kg; it must be positive")
    eig = np.linalg.eigvalsh(inertia)
    if not eig[0] > 0:
        raise ScenarioError(
            f"{_mjcf_key(key)}: the vehicle's inertia is not positive definite (eigenvalues {eig.tolist()})"
        )
    B = np.zeros((4, 4))
    limits = []
    for i in range(4):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"#{i}"
        if model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_SITE:
            raise ScenarioError(
                f"{_mjcf_key(key)}: actuator {name!r} is not a site transmission; quadfl reads rotors "
                "and body moments from site actuators"
            )
        site = int(model.actuator_trnid[i, 0])
        if int(model.site_bodyid[site]) not in subtree:
            raise ScenarioError(f"{_mjcf_key(key)}: actuator {name!r} acts on a site outside the vehicle {root_name!r}")
        if (
            model.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED
            or model.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_NONE
            or model.actuator_dyntype[i] != mujoco.mjtDyn.mjDYN_NONE
        ):
            raise ScenarioError(
                f"{_mjcf_key(key)}: actuator {name!r} is not a plain force/moment actuator "
                "(fixed gain, no bias, no dynamics)"
            )
        gain = float(model.actuator_gainprm[i, 0])
        R = data.site_xmat[site].reshape(3, 3)
        gear = model.actuator_gear[i]
        force = gain * (R @ gear[:3])
        moment = gain * (R @ gear[3:6])
        if np.hypot(force[0], force[1]) > 1e-9 * max(float(np.linalg.norm(force)), 1e-300):
            raise ScenarioError(
                f"{_mjcf_key(key)}: actuator {name!r} produces force {np.round(force, 6).tolist()} off the body "
                "z axis; the paper's law needs thrust along body z"
            )
        r = data.site_xpos[site] - com
        B[:, i] = [force[2], *(np.cross(r, force) + moment)]
        lo, hi = (
            (float(x) for x in model.actuator_ctrlrange[i]) if model.actuator_ctrllimited[i] else (-math.inf, math.inf)
        )
        if model.actuator_forcelimited[i] and gain != 0:
            # MuJoCo clamps the force gain * ctrl to forcerange: as a command range, forcerange / gain
            f_lo, f_hi = sorted(float(x) / gain for x in model.actuator_forcerange[i])
            lo, hi = max(lo, f_lo), min(hi, f_hi)
            if not lo < hi:
                raise ScenarioError(
                    f"{_mjcf_key(key)}: actuator {name!r}: ctrlrange and forcerange leave no command range"
                )
        limits.append((lo, hi))
    s = np.linalg.svd(B, compute_uv=False)
    if s[-1] <= 1e-9 * s[0] or s[0] / s[-1] > 1e8:
        raise ScenarioError(
            f"{_mjcf_key(key)}: {path.name}: {describe_rank_deficiency(B)}; the paper's law cannot fly this model"
        )
    notices = list(notes)
    if not keep_fluid:
        off = []
        if model.opt.density or model.opt.viscosity:
            off.append(f"fluid forces (density {model.opt.density:g}, viscosity {model.opt.viscosity:g})")
        if not model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT and model.ngeom > 0:
            off.append("contacts")
        if off:
            notices.append(
                f"{path.name}: {' and '.join(off)} turned off for the cross-validated plant "
                f"(the analytic model has neither; {key}.keep_fluid = true keeps them)"
            )
    lim = None
    if any(math.isfinite(lo) or math.isfinite(hi) for lo, hi in limits):
        lim = tuple((lo, hi) for lo, hi in limits)
    arm = float(np.max(np.hypot(*(data.site_xpos[model.actuator_trnid[:, 0]] - com)[:, :2].T))) or 1.0
    try:
        params = QuadParams(
            mass=mass,
            Ixx=inertia[0, 0],
            Iyy=inertia[1, 1],
            Izz=inertia[2, 2],
            Ixy=inertia[0, 1],
            Ixz=inertia[0, 2],
            Iyz=inertia[1, 2],
            g=g,
            c=max(abs(B[3]).max(), 1e-12),
            arm_length=arm,
            frame="custom",
            com_B=tuple(com.tolist()),
            allocation_B=tuple(tuple(row) for row in B.tolist()),
            rotor_limits=lim,
            name=path.stem,
        )
    except VehicleError as exc:
        name = {
            "g": "gravity",
            "allocation_B": "the actuators' allocation B",
            "com_B": "the COM",
            "arm_length": "the rotor sites' distance",
            "c": "the yaw gears",
        }.get(exc.key)
        detail = str(exc) if name is None else name + str(exc)[len(exc.key) :]
        raise ScenarioError(f"{_mjcf_key(key)}: {path.name}: the vehicle's {detail}") from None
    return Vehicle(
        params=params,
        kind="mjcf",
        name=path.stem,
        mjcf_path=path.resolve(),
        mjcf_sha256=hashlib.sha256(raw).hexdigest(),
        body=root_name,
        keep_fluid=keep_fluid,
        notices=tuple(notices),
    )


def vehicle_from_option(text: str, option: str = "--vehicle") -> Vehicle:
    """A vehicle from a command-line value: a preset name, an MJCF file (``.xml``) or a TOML file with a
    ``[vehicle]`` table (``.toml``, :func:`vehicle_from_toml`)."""
    if text in PRESETS:
        return parse_vehicle({"preset": text}, key=option)
    if text.endswith(".xml"):
        return import_mjcf(Path(text), key=option)
    if text.endswith(".toml"):
        return vehicle_from_toml(text, option)
    raise ScenarioError(
        f"{option}: {text!r} is neither a preset ({', '.join(PRESETS)}), an MJCF file (.xml) nor a vehicle "
        "TOML file (.toml)"
    )


def vehicle_from_toml(path: str | Path, option: str = "--vehicle") -> Vehicle:
    """The ``[vehicle]`` table (with its ``[vehicle.rotor]`` and ``[vehicle.aero]``) of a TOML file: what
    ``quadfl identify --out`` writes, or any scenario file (its other tables are not read). Paths in it
    (``mjcf``) are relative to the file's folder.

    Raises
    ------
    ScenarioError
        One line: the file unreadable, too large or not TOML (:func:`quadfl.tomlfile.read_toml`), no
        ``[vehicle]`` table, or a bad key, named as ``OPTION FILE: vehicle.KEY``.
    """
    from quadfl.tomlfile import read_toml

    path = Path(path)
    data = read_toml(path, option)
    if "vehicle" not in data:
        raise ScenarioError(f"{option}: {str(path)!r} has no [vehicle] table")
    return parse_vehicle(data["vehicle"], path.resolve().parent, f"{option} {path.name}: vehicle")


def vehicle_from_metadata(md: dict | None) -> Vehicle:
    """The vehicle of a saved log (its ``metadata["vehicle"]``); the paper's when absent."""
    if not md:
        return PAPER_VEHICLE
    if not isinstance(md, dict):
        raise LogError(f"log metadata: vehicle: expected a table, got {_one_line(repr(md))}")
    if md.get("kind") == "mjcf":
        path, body = md.get("mjcf"), md.get("body")
        if not isinstance(path, str) or not path or not (body is None or isinstance(body, str)):
            raise LogError(
                f"log metadata: vehicle.mjcf: expected a path (and a body name), got {_one_line(repr(path))}"
            )
        return import_mjcf(path, body=body, keep_fluid=bool(md.get("keep_fluid", False)))
    try:
        params = QuadParams.from_dict(md["params"])
    except (KeyError, TypeError, ValueError) as exc:  # VehicleError is a ValueError too
        raise LogError(f"log metadata: vehicle.params: {_one_line(exc)}") from None
    vehicle = (
        PAPER_VEHICLE
        if params == PAPER_PARAMS
        else Vehicle(params=params, kind=str(md.get("kind", "parameters")), name=str(md.get("name", "custom")))
    )
    if "rotor" in md or "aero" in md:
        try:
            rotor = RotorModel(**md["rotor"]) if isinstance(md.get("rotor"), dict) else None
            aero = AeroModel(**md["aero"]) if isinstance(md.get("aero"), dict) else None
        except (TypeError, ValueError) as exc:
            raise LogError(f"log metadata: vehicle.rotor / aero: {_one_line(exc)}") from None
        preset = md.get("preset", "")
        vehicle = replace(vehicle, rotor=rotor, aero=aero, preset=preset if isinstance(preset, str) else "")
    return vehicle


def apply_plant_params(model: mujoco.MjModel, params: QuadParams, vehicle: Vehicle | None = None) -> None:
    """Write mass, COM, inertia, rotor positions and yaw coefficients of ``params`` into the vehicle's
    generated ``model`` (free body ``quad``, sites ``thrust1..4``), then mj_setConst.

    An imported MJCF has its own geometry: only its mass and inertia can change, and only when
    the vehicle is a single body."""
    vehicle = PAPER_VEHICLE if vehicle is None else vehicle
    body = model.body(vehicle.body)
    if vehicle.kind == "mjcf":
        if model.body_subtreemass[body.id] != model.body_mass[body.id]:
            raise ScenarioError(f"plant: {vehicle.name} has child bodies; its mass and inertia cannot be overridden")
        if params.allocation_B != vehicle.params.allocation_B or params.com_B != vehicle.params.com_B:
            raise ScenarioError(f"plant: {vehicle.name} is an imported MJCF; its rotor geometry cannot be overridden")
    body.mass[:] = params.mass
    inertia, iquat = principal_inertia(params.inertia)
    body.inertia[:] = inertia
    body.iquat[:] = iquat
    body.ipos[:] = params.com
    if vehicle.kind != "mjcf":
        signs = params.rotor_yaw_signs
        pos = params.rotor_positions
        for i in range(4):
            model.site(f"thrust{i + 1}").pos[:] = pos[i]
            model.actuator(f"rotor{i + 1}").gear[5] = signs[i] * params.c
    mujoco.mj_setConst(model, mujoco.MjData(model))
