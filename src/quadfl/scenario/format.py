"""Scenario files (TOML): the paper's simulations and any user-written scenario.

Every check happens here, before any simulation; errors are one line naming the offending key.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from quadfl.control.gains import CG1, NAMED_GAINS, Gains, LqrWeights, gains_from_weights
from quadfl.control.paper import SINGULAR_TOLERANCE
from quadfl.errors import QuadflError, ReferenceError_, ScenarioError, did_you_mean
from quadfl.model.state import QuadState
from quadfl.model.vehicle import PAPER_VEHICLE, PRESET_ROTOR_RADIUS, Vehicle, parse_vehicle
from quadfl.scenario.realism import Realism
from quadfl.tomlfile import MAX_TOML_BYTES, MAX_TOML_DEPTH, loads_toml, read_toml  # the reader's home
from quadfl.trajectory.reference import Trajectory, check_horizon
from quadfl.trajectory.waypoints import WaypointTrajectory, check_duration

__all__ = [
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "parse_realism",
    "builtin_names",
    "ENGINES",
    "read_toml",
    "loads_toml",
    "check_duration",
    "MAX_TOML_BYTES",
    "MAX_TOML_DEPTH",
    "parse_controller_options",
]

ENGINES = ("mujoco", "analytic")
_TOP_KEYS = {
    "name",
    "duration",
    "dt",
    "gains",
    "engine",
    "initial",
    "reference",
    "description",
    "realism",
    "vehicle",
    "plant",
    "controller",
    "requirement",
}
_INITIAL_KEYS = ("position", "velocity", "attitude", "attitude_rate")
_INITIAL_INPUT_KEYS = ("position", "velocity", "attitude", "attitude_deg", "quaternion", "attitude_rate", "body_rate")
_CONTROLLER_KEYS = ("name", "options")
QUATERNION_TOLERANCE = 1e-3
"""Largest | |q| - 1 | of an ``[initial] quaternion``: four typed digits are enough; it is then normalised."""
_REFERENCE_KEYS = ("x", "y", "z", "yaw")
MAX_STEPS = 50_000_000
INITIAL_LIMIT = 1e10
"""Largest |initial state component|: MuJoCo's mjMAXVAL, beyond which mj_step resets the simulation
(the run would go on from rest, as if nothing had happened) instead of diverging."""


@dataclass(frozen=True)
class Scenario:
    """A closed-loop experiment: initial state, reference, gains, step and horizon.

    Attributes
    ----------
    name : label.
    duration : horizon [s].
    dt : physics and control step [s].
    gains : controller gains.
    engine : "mujoco" or "analytic".
    initial : initial state (alpha' in Euler rates).
    reference : reference trajectory.
    description : free text.
    realism : realism toggles (``[realism]`` table); all off by default. The actuator limits of the
        simulated vehicle (``[plant]``, else ``[vehicle]``) become ``realism.rotor_limits`` unless the
        table sets its own (an override).
    vehicle : the vehicle the controller is designed for (``[vehicle]``; the paper's by default); it
        is also the simulated plant unless ``plant`` is given.
    plant : the simulated vehicle when it differs from the controller's (``[plant]``, which starts from
        ``[vehicle]``: the keys it gives replace the vehicle's), else None.
    vehicle_limits : whether ``realism.rotor_limits`` are the plant vehicle's own.
    gains_given : whether the file gave ``gains``; if not, ``gains`` is :data:`~quadfl.control.gains.CG1` as a
        placeholder that no controller flown on this scenario uses (only a ``[controller]`` whose
        constructor takes no ``gains`` may leave it out), and nothing should report it.
    controller : ``[controller] name``: a registry name or ``FILE.py:CLASS`` (the path made absolute,
        relative to the scenario's folder), or None for the paper's law. The command line's
        ``--controller`` replaces it.
    controller_options : ``[controller] options``: keyword arguments of the controller's constructor
        (TOML values), used when the scenario's own controller flies it.
    requirements : ``[[requirement]]`` tables as ``(name, formula)`` text pairs, kept raw (checked for
        shape only: :mod:`quadfl.verify` parses them; ``quadfl run`` prints each one's robustness).
    """

    name: str
    duration: float
    dt: float
    gains: Gains
    engine: str
    initial: QuadState
    reference: Trajectory | WaypointTrajectory
    description: str = ""
    realism: Realism = Realism()
    vehicle: Vehicle = PAPER_VEHICLE
    plant: Vehicle | None = None
    vehicle_limits: bool = False
    """Whether ``realism.rotor_limits`` are the plant vehicle's own (not a ``[realism]`` override)."""
    gains_given: bool = True
    controller: str | None = None
    controller_options: dict[str, Any] = field(default_factory=dict)
    requirements: tuple[tuple[str, str], ...] = ()

    def with_vehicle(self, vehicle: Vehicle, plant: Vehicle | None = None) -> Scenario:
        """A copy flying ``vehicle`` (and simulating ``plant`` if given); the actuator limits follow the
        new plant vehicle unless ``[realism]`` set its own."""
        realism, own = self.realism, self.vehicle_limits
        if own or realism.rotor_limits is None:
            limits = (plant or vehicle).params.rotor_limits
            realism, own = replace(realism, rotor_limits=limits), limits is not None
        return replace(self, vehicle=vehicle, plant=plant, realism=realism, vehicle_limits=own)

    @property
    def plant_vehicle(self) -> Vehicle:
        """The simulated vehicle: ``plant`` if given, else ``vehicle``."""
        return self.vehicle if self.plant is None else self.plant

    def __post_init__(self) -> None:
        # However a Scenario is made (file, overrides, dataclasses.replace, the Python API): a horizon
        # whose step count cannot be allocated is refused before any array is.
        _check_step_count(self.duration, self.dt, "dt")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    def with_overrides(
        self,
        *,
        engine: str | None = None,
        dt: float | None = None,
        duration: float | None = None,
        duration_key: str = "--duration",
    ) -> Scenario:
        """A copy with CLI overrides, validated like file values (the reference included: finite at
        every sample time of the new horizon; a waypoint course not at rest at its end not run past
        it, :func:`check_duration`). ``duration_key`` names the duration's source in that message
        (a sweep spec's ``duration``)."""
        changes: dict[str, Any] = {}
        if engine is not None:
            changes["engine"] = _engine(engine, "--engine")
        if dt is not None:
            changes["dt"] = _positive(dt, "--dt")
        if duration is not None:
            changes["duration"] = _positive(duration, "--duration")
        key = "--dt" if dt is not None else ("--duration" if duration is not None else "dt")
        _check_steps(changes.get("duration", self.duration), changes.get("dt", self.dt), key)
        if duration is not None:
            check_duration(self.reference, changes["duration"], duration_key)
        out = replace(self, **changes)
        if out.realism.control_dt is not None:
            _check_control_dt(out.realism.control_dt, out.dt, "--dt" if dt is not None else "realism.control_dt")
        if (out.dt, out.n_steps) != (self.dt, self.n_steps):
            _check_reference_horizon(out.reference, out.dt, out.n_steps)
        return out


def _is_finite(value: int | float) -> bool:
    """math.isfinite, false for an integer beyond the float range (TOML integers have any size in tomllib)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _positive(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{key}: expected a number, got {_show(value)}")
    if not _is_finite(value):
        raise ScenarioError(f"{key}: must be finite, got {_show(value)}")
    value = float(value)
    if value <= 0:
        raise ScenarioError(f"{key}: must be positive, got {value!r}")
    return value


def _engine(value: Any, key: str) -> str:
    if value not in ENGINES:
        raise ScenarioError(f"{key}: unknown engine {_show(value)}; choose one of {', '.join(ENGINES)}")
    return value


def _check_step_count(duration: Any, dt: Any, key: str) -> None:
    try:
        n = float(duration) / float(dt)
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        raise ScenarioError(f"{key}: duration {duration!r} and dt {dt!r} do not give a number of steps") from None
    if not n <= MAX_STEPS:  # NaN fails too
        raise ScenarioError(f"{key}: duration / dt = {n:.3g} steps exceeds the limit of {MAX_STEPS}")


def _check_reference_horizon(traj, dt: float, n: int) -> None:
    """The reference and the derivatives the law uses, finite at every sample time of the run (after
    the memory check of the run: sampling 1e7 steps takes seconds, a refusal must not)."""
    from quadfl.scenario.memory import check_steps_memory

    check_steps_memory(n, n * dt, dt)
    try:
        check_horizon(traj, dt, n)
    except ReferenceError_ as exc:
        raise ScenarioError(str(exc)) from None


def _check_steps(duration: float, dt: float, key: str) -> None:
    _check_step_count(duration, dt, key)
    n = duration / dt
    if n < 1:
        raise ScenarioError(f"{key}: dt = {dt!r} is longer than the duration {duration!r}")
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise ScenarioError(f"{key}: duration {duration!r} is not a whole number of steps dt = {dt!r}")


def _vector(value: Any, key: str, length: int = 3) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length:
        raise ScenarioError(f"{key}: expected a list of {length} numbers, got {_show(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ScenarioError(f"{key}: expected numbers, got {_show(v)}")
        if not _is_finite(v):
            raise ScenarioError(f"{key}: values must be finite, got {_show(v)}")
    return np.array(value, dtype=float)


def _gains(value: Any) -> Gains:
    if isinstance(value, str):
        if value not in NAMED_GAINS:
            raise ScenarioError(
                f"gains: unknown gains {_show(value)}; use one of {', '.join(NAMED_GAINS)} or a [gains] table"
            )
        return NAMED_GAINS[value]
    if not isinstance(value, dict):
        raise ScenarioError(f"gains: expected a name or a table, got {_show(value)}")
    keys = set(value)
    explicit = {"k_psi", "K"}
    weights = {"q", "r", "omega_n", "zeta"}
    unknown = keys - explicit - weights - {"name"}
    if unknown:
        bad = sorted(map(str, unknown))[0]
        raise ScenarioError(
            f"gains.{bad}: unknown key; {did_you_mean(bad, explicit | weights | {'name'}, 'keys')} "
            "(k_psi and K, or q, r, omega_n, zeta)"
        )
    name = str(value.get("name", "custom"))
    if keys & explicit and keys & weights:
        raise ScenarioError("gains: give either k_psi and K, or q, r, omega_n (and zeta), not both")
    if keys & explicit:
        for key in ("k_psi", "K"):
            if key not in value:
                raise ScenarioError(f"gains.{key}: missing key")
        k_psi = _vector(value["k_psi"], "gains.k_psi", 2)
        K = _vector(value["K"], "gains.K", 4)
        if np.any(k_psi <= 0):
            raise ScenarioError(f"gains.k_psi: must be positive for eq. (9) to be stable, got {k_psi.tolist()}")
        gains = Gains(k_psi=(k_psi[0], k_psi[1]), K=K, name=name)
        A_cl_poly = np.roots(np.concatenate([[1.0], K[::-1]]))
        if np.any(A_cl_poly.real >= 0):
            raise ScenarioError(f"gains.K: eq. (15) is not stable with K = {K.tolist()} (a root has Re >= 0)")
        return gains
    for key in ("q", "r", "omega_n"):
        if key not in value:
            raise ScenarioError(f"gains.{key}: missing key")
    q = _vector(value["q"], "gains.q", 4)
    if np.any(q < 0):
        raise ScenarioError(f"gains.q: weights must be >= 0, got {q.tolist()}")
    r = _positive(value["r"], "gains.r")
    omega_n = _positive(value["omega_n"], "gains.omega_n")
    zeta = _positive(value.get("zeta", 1.0), "gains.zeta")
    if not (math.isfinite(omega_n * omega_n) and math.isfinite(2.0 * zeta * omega_n)):
        raise ScenarioError(f"gains.omega_n: yaw gains omega_n^2 = {omega_n:g}^2 and 2 zeta omega_n overflow")
    try:
        return gains_from_weights(LqrWeights(q=tuple(q), r=r, omega_n=omega_n, zeta=zeta, name=name))
    except Exception as exc:
        raise ScenarioError(f"gains.q: LQR design failed ({exc})") from None


def _unknown(table: dict, allowed, key: str, what: str = "") -> None:
    """One line naming the first unknown key of ``table`` (``key.name``) and the nearest valid names."""
    unknown = set(table) - set(allowed)
    if unknown:
        bad = sorted(map(str, unknown))[0]
        shown = key_text(bad)
        where = f"{key}.{shown}" if key else shown
        raise ScenarioError(f"{where}: unknown key{what}; {did_you_mean(bad, allowed, 'keys')}")


def key_text(key: object, limit: int = 40) -> str:
    """A TOML key as written in a message: bare when it is a bare key, else quoted (a quoted TOML key
    may hold newlines or be long), on one line."""
    text = str(key)
    if re.fullmatch(rf"[A-Za-z0-9_-]{{1,{limit}}}", text):
        return text
    return _show(text, limit)


def _initial_state(initial: Any) -> QuadState:
    """The ``[initial]`` table: position (required), velocity, one of attitude / attitude_deg /
    quaternion, one of attitude_rate / body_rate; converted with :mod:`quadfl.model.kinematics`."""
    from quadfl.model import kinematics

    if not isinstance(initial, dict):
        raise ScenarioError(f"initial: expected a table, got {_show(initial)}")
    _unknown(initial, _INITIAL_INPUT_KEYS, "initial")
    if "position" not in initial:
        raise ScenarioError("initial.position: missing key")
    given = [k for k in ("attitude", "attitude_deg", "quaternion") if k in initial]
    if len(given) > 1:
        raise ScenarioError(
            f"initial.{given[1]}: give one of attitude (rad), attitude_deg or quaternion, not {' and '.join(given)}"
        )
    if "attitude_rate" in initial and "body_rate" in initial:
        raise ScenarioError("initial.body_rate: give attitude_rate (Euler rates) or body_rate (omega_B), not both")
    vectors = {k: _vector(initial.get(k, [0.0, 0.0, 0.0]), f"initial.{k}") for k in ("position", "velocity")}
    akey = given[0] if given else "attitude"
    if akey == "quaternion":
        q = _vector(initial["quaternion"], "initial.quaternion", 4)
        norm = float(np.sqrt(q @ q)) if np.abs(q).max() < 1e150 else math.inf
        if not abs(norm - 1.0) <= QUATERNION_TOLERANCE:
            raise ScenarioError(
                f"initial.quaternion: expected a unit quaternion (w, x, y, z), got norm {norm:.6g} "
                f"(| |q| - 1 | must be <= {QUATERNION_TOLERANCE:g})"
            )
        alpha = kinematics.euler_from_quat(q / norm)
    else:
        alpha = _vector(initial.get(akey, [0.0, 0.0, 0.0]), f"initial.{akey}")
        if akey == "attitude_deg":
            alpha = np.deg2rad(alpha)
        for i, axis in ((0, "roll phi"), (1, "pitch theta")):
            if abs(alpha[i]) > math.pi / 2:
                shown = f"{math.degrees(alpha[i]):g} deg" if akey == "attitude_deg" else f"{alpha[i]:g} rad"
                hint = (
                    "attitude is in radians: for degrees write attitude_deg = [...]"
                    if akey == "attitude"
                    else "a tilt beyond 90 deg is a quaternion's to give"
                )
                raise ScenarioError(
                    f"initial.{akey}: {axis} = {shown} is beyond +-pi/2 (90 deg); {hint}, or give initial.quaternion"
                )
    alpha = np.asarray(alpha, dtype=float)
    theta = alpha[1]
    if abs(math.cos(theta)) < SINGULAR_TOLERANCE:
        raise ScenarioError(f"initial.{akey}: theta = {theta:g} rad is at the cos(theta) = 0 singularity of J and N")
    vectors["attitude"] = alpha
    if "body_rate" in initial:
        omega = _vector(initial["body_rate"], "initial.body_rate")
        rkey = "body_rate"
        with np.errstate(all="ignore"):
            vectors["attitude_rate"] = kinematics.euler_rates_from_body_rates(alpha, omega)
    else:
        rkey = "attitude_rate"
        vectors["attitude_rate"] = _vector(initial.get("attitude_rate", [0.0, 0.0, 0.0]), "initial.attitude_rate")
    for k, v in vectors.items():
        name = rkey if k == "attitude_rate" else (akey if k == "attitude" else k)
        peak = float(np.abs(v).max())
        if not peak <= INITIAL_LIMIT:
            raise ScenarioError(
                f"initial.{name}: {peak:.3g} exceeds {INITIAL_LIMIT:g} (MuJoCo would reset "
                "the simulation instead of diverging)"
            )
    return QuadState(**vectors)


def _controller_table(value: Any, base_dir: Path | None) -> tuple[str | None, dict[str, Any]]:
    """``[controller]``: ``name`` (registry name or FILE.py:CLASS, relative to the scenario's folder) and
    ``options`` (a table of the constructor's keyword arguments)."""
    if not isinstance(value, dict):
        raise ScenarioError(f"controller: expected a table with name and options, got {_show(value)}")
    _unknown(value, _CONTROLLER_KEYS, "controller")
    name = value.get("name")
    if name is not None:
        if not isinstance(name, str) or not name:
            raise ScenarioError(f'controller.name: expected a controller name or "FILE.py:CLASS", got {_show(name)}')
        from quadfl.control import REGISTRY
        from quadfl.control.policy import is_policy_spec, resolve_policy_path

        path, sep, cls = name.rpartition(":")
        if is_policy_spec(name):  # policy:FILE.zip, onnx:FILE.onnx, torchscript:FILE.pt, relative to the folder
            try:
                name = resolve_policy_path(name, base_dir)
            except QuadflError as exc:
                raise ScenarioError(str(exc)) from None
            sep = ""
        elif not sep:
            if name not in REGISTRY:
                raise ScenarioError(
                    f"controller.name: unknown controller {_show(name)}; {did_you_mean(name, REGISTRY, 'names')} "
                    '(or "FILE.py:CLASS")'
                )
        else:
            if not path or not cls:
                raise ScenarioError(f"controller.name: expected FILE.py:CLASS, got {_show(name)}")
            if base_dir is not None and not Path(path).is_absolute():
                path = (Path(base_dir) / path).as_posix()
            if not Path(path).is_file():  # imported (its code run) only when the controller is built
                raise ScenarioError(f"controller.name: no such file {_show(path, 200)}")
            name = f"{path}:{cls}"
    options = value.get("options", {})
    if not isinstance(options, dict):
        raise ScenarioError(f"controller.options: expected a table of keyword arguments, got {_show(options)}")
    for key in options:
        check_option_name(key, f"controller.options.{key}")
    return name, dict(options)


def check_option_name(key: str, where: str) -> None:
    """A controller option must be a Python keyword name other than ``params`` and ``gains``."""
    import keyword

    if not isinstance(key, str) or not key.isidentifier() or keyword.iskeyword(key):
        raise ScenarioError(f"{where}: {key!r} is not a keyword-argument name")
    if key in ("params", "gains"):
        raise ScenarioError(f"{where}: {key} is passed by quadfl itself (the vehicle's params, the scenario's gains)")


def _plant_table(plant: Any, vehicle: Any) -> Any:
    """The ``[plant]`` table as parsed: the scenario's ``[vehicle]`` table (the paper's preset without
    one) with the keys ``[plant]`` gives replaced, unless ``[plant]`` names its own preset or mjcf."""
    if not isinstance(plant, dict) or "preset" in plant or "mjcf" in plant:
        return plant
    base = vehicle if isinstance(vehicle, dict) else {"preset": "paper"}
    if "mjcf" in base:
        own = set(plant) - {"rotor_limits", "name"}
        if not own:
            return {**base, **plant}
        if {"mass", "inertia"} <= set(plant):
            return plant  # a full parameter table of its own
        bad = sorted(own)[0]
        raise ScenarioError(
            f"plant.{bad}: the [vehicle] is an MJCF model, whose {bad} is the file's; give [plant] "
            "its own mjcf, preset, or a full parameter table (mass, inertia, ...)"
        )
    merged = {k: v for k, v in base.items() if k != "name"}
    if "rotor_positions" in plant:
        merged.pop("arm_length", None)
        merged.pop("frame", None)
    if "arm_length" in plant or "frame" in plant:
        merged.pop("rotor_positions", None)
    merged.update(plant)
    return merged


def _plant_vehicle(data: dict[str, Any], vehicle: Vehicle, base_dir: Path | None) -> Vehicle | None:
    """The ``[plant]`` vehicle, or None. A plant that starts from the ``[vehicle]`` (no preset or mjcf
    of its own) and changes its parameters is simulated on the ``[vehicle]``'s model with them written
    in (:attr:`~quadfl.model.vehicle.Vehicle.model_base`): what a sweep's ``plant.*`` override does,
    so that a counterexample file written from a sweep or a verify campaign runs bit for bit alike."""
    if "plant" not in data:
        return None
    table = data["plant"]
    plant = parse_vehicle(_plant_table(table, data.get("vehicle")), base_dir, "plant")
    derived = isinstance(table, dict) and "preset" not in table and "mjcf" not in table
    if derived and vehicle.kind != "mjcf" and plant.kind != "mjcf" and plant.params != vehicle.params:
        plant = replace(plant, model_base=vehicle)
    return plant


_KEY_ERROR = re.compile(r"(?s)(?P<key>[^\s:][^:]*): (?P<kind>unknown key|missing key)(?P<rest>.*)")
"""A message about a key of a file: ``KEY: unknown key; ...`` or ``KEY: missing key ...``."""


def name_source(message: str, source: str) -> str:
    """``message`` (an error in the scenario ``source``) naming the file, as the top-level keys'
    messages do: ``KEY: unknown key in FILE; did you mean ...`` and ``KEY: missing key in FILE``;
    any other ``KEY: reason`` gets `` (in FILE)`` at its end. Unchanged where it names ``source``."""
    if source in message:
        return message
    found = _KEY_ERROR.fullmatch(message)
    if found:
        return f"{found['key']}: {found['kind']} in {source}{found['rest']}"
    return f"{message} (in {source})"


def parse_scenario(
    data: dict[str, Any],
    source: str = "<scenario>",
    base_dir: Path | None = None,
    *,
    flown_controller: str | None = None,
) -> Scenario:
    """Validate a parsed TOML document and build a :class:`Scenario`; ``base_dir`` resolves a
    relative ``vehicle.mjcf`` path and ``[controller] name = "FILE.py:CLASS"`` (the scenario file's folder).

    ``flown_controller``: the controller that will fly it where the caller replaces the file's ``[controller]``
    (``quadfl run --controller``): whether ``gains`` may be left out is decided for that controller,
    not for the file's. Every error names ``source`` (a file's path; not the placeholder
    ``"<scenario>"`` of a table built in code) with :func:`name_source`.
    """
    try:
        return _parse_scenario(data, source, base_dir, flown_controller)
    except QuadflError as exc:
        if source == "<scenario>" or not exc.args or not isinstance(exc.args[0], str):
            raise
        exc.args = (name_source(exc.args[0], source), *exc.args[1:])
        raise exc from None


def _parse_scenario(data: dict[str, Any], source: str, base_dir: Path | None, flown_controller: str | None) -> Scenario:
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario: {source} is not a table")
    _unknown(data, _TOP_KEYS, "", f" in {source}")
    controller, options = _controller_table(data["controller"], base_dir) if "controller" in data else (None, {})
    for key in ("name", "duration", "dt", "initial", "reference"):
        if key not in data:
            raise ScenarioError(f"{key}: missing key in {source}")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"name: expected a non-empty string, got {_show(name)}")
    duration = _positive(data["duration"], "duration")
    dt = _positive(data["dt"], "dt")
    _check_steps(duration, dt, "dt")
    gains_given = "gains" in data
    flies = flown_controller if flown_controller is not None else controller  # the controller that will fly it
    if gains_given:
        gains = _gains(data["gains"])
    elif flies is None or ":" not in flies:
        who = "the paper's law (the default controller)" if flies is None else f"controller {flies!r}"
        raise ScenarioError(
            f'gains: missing key in {source}; {who} uses it: give gains = "CG1", "CG2" or a '
            "[gains] table (only a FILE.py:CLASS controller, in [controller] or --controller, that takes no gains "
            "may leave it out)"
        )
    else:
        gains = CG1  # a placeholder (gains_given = False): the controller takes none
    engine = _engine(data.get("engine", "mujoco"), "engine")
    state = _initial_state(data["initial"])

    ref = data["reference"]
    if not isinstance(ref, dict):
        raise ScenarioError("reference: expected a table with x, y, z, yaw (or waypoints)")
    traj: Trajectory | WaypointTrajectory
    if "waypoints" in ref:  # a minimum-snap course through timed waypoints
        from quadfl.trajectory.waypoints import parse_waypoint_reference

        traj = parse_waypoint_reference(ref, duration)
    else:
        from quadfl.trajectory.waypoints import WAYPOINT_KEYS

        _unknown(ref, _REFERENCE_KEYS + WAYPOINT_KEYS, "reference")
        for axis in _REFERENCE_KEYS:
            if axis not in ref:
                raise ScenarioError(f"reference.{axis}: missing key")
        for k in WAYPOINT_KEYS:
            if k in ref:
                raise ScenarioError(
                    f"reference.{k}: belongs to a waypoint course (reference.waypoints), not to x, y, z, yaw expressions"
                )
        try:
            traj = Trajectory.from_strings(*(ref[a] for a in _REFERENCE_KEYS))
        except ReferenceError_ as exc:
            raise ScenarioError(str(exc)) from None
    _check_reference_horizon(traj, dt, int(round(duration / dt)))
    description = str(data.get("description", ""))
    vehicle = parse_vehicle(data["vehicle"], base_dir, "vehicle") if "vehicle" in data else PAPER_VEHICLE
    plant = _plant_vehicle(data, vehicle, base_dir)
    flown = plant or vehicle
    realism = parse_flown_realism(data.get("realism", {}), dt, flown)
    actuator_limits = (plant or vehicle).params.rotor_limits
    vehicle_limits = realism.rotor_limits is None and actuator_limits is not None
    if vehicle_limits:
        realism = replace(realism, rotor_limits=actuator_limits)
    requirements = _requirement_tables(data.get("requirement", []))
    return Scenario(
        name=name,
        duration=duration,
        dt=dt,
        gains=gains,
        engine=engine,
        initial=state,
        reference=traj,
        description=description,
        realism=realism,
        vehicle=vehicle,
        plant=plant,
        vehicle_limits=vehicle_limits,
        gains_given=gains_given,
        controller=controller,
        controller_options=options,
        requirements=requirements,
    )


def _requirement_tables(value: Any) -> tuple[tuple[str, str], ...]:
    """``[[requirement]]``: an array of tables, each with a string ``name`` and ``formula`` (kept raw)."""
    if not isinstance(value, list):
        raise ScenarioError(f"requirement: expected [[requirement]] tables with name and formula, got {_show(value)}")
    out = []
    for i, table in enumerate(value):
        if not isinstance(table, dict):
            raise ScenarioError(f"requirement[{i}]: expected a table with name and formula, got {_show(table)}")
        _unknown(table, ("name", "formula"), f"requirement[{i}]")
        for key in ("name", "formula"):
            if not isinstance(table.get(key), str) or not table[key].strip():
                got = "nothing" if key not in table else _show(table[key])
                raise ScenarioError(f"requirement[{i}].{key}: expected a non-empty string, got {got}")
        out.append((table["name"], table["formula"]))
    names = [n for n, _ in out]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ScenarioError(f"requirement[{i}].name: {n!r} is given twice")
    return tuple(out)


def _show(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_REALISM_KEYS = {
    "rotor_limits",
    "rotor_lag",
    "noise",
    "control_dt",
    "wind",
    "seed",
    "latency",
    "latency_periods",
    "ground_effect",
    "imu",
    "fix",
    "estimator",
}
_GROUND_KEYS = ("floor_height", "rotor_radius", "min_height_ratio")
_NOISE_KEYS = ("position", "velocity", "attitude", "attitude_rate")
_WIND_KEYS = {"velocity", "gust_std", "gust_time", "drag"}


def _nonnegative(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not _is_finite(value):
        raise ScenarioError(f"{key}: expected a finite number, got {_show(value)}")
    if value < 0:
        raise ScenarioError(f"{key}: must be >= 0, got {value!r}")
    return float(value)


def _check_control_dt(control_dt: float, dt: float, key: str) -> None:
    ratio = control_dt / dt
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise ScenarioError(f"{key}: control_dt = {control_dt!r} is not an integer multiple of dt = {dt!r}")


def _table(value: Any, key: str, allowed) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {_show(value)}")
    _unknown(value, allowed, key)
    return value


def _latency(value: dict, dt: float, control_dt: float | None, key: str) -> float:
    """``latency`` [s] (a multiple of dt) or ``latency_periods`` (control periods), as seconds."""
    if "latency" in value and "latency_periods" in value:
        raise ScenarioError(f"{key}.latency_periods: give latency [s] or latency_periods, not both")
    if "latency_periods" in value:
        k = value["latency_periods"]
        if isinstance(k, bool) or not isinstance(k, int) or k < 0 or k > 10**6:
            raise ScenarioError(
                f"{key}.latency_periods: expected a whole number of control periods >= 0, got {_show(k)}"
            )
        return k * (dt if control_dt is None else control_dt)
    latency = _nonnegative(value.get("latency", 0.0), f"{key}.latency")
    if latency > 0:
        ratio = latency / dt
        if not ratio <= 10**6:  # (before round(): 1e308 / dt overflows to inf)
            raise ScenarioError(f"{key}.latency: {latency!r} s is more than 1e6 steps of dt = {dt!r} s")
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            raise ScenarioError(f"{key}.latency: {latency!r} s is not a whole number of steps dt = {dt!r} s")
        if ratio > 10**6:
            raise ScenarioError(f"{key}.latency: {latency!r} s is more than 1e6 steps of dt = {dt!r} s")
    return latency


def _ground_effect(value: Any, rotor_radius: float | None, key: str):
    from quadfl.errors import VehicleError
    from quadfl.model.rotor import GroundEffect

    table = _table(value, key, _GROUND_KEYS)
    kw = {}
    for k in _GROUND_KEYS:
        if k in table:
            v = table[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not _is_finite(v) or abs(v) > 1e7:
                raise ScenarioError(f"{key}.{k}: expected a finite number, got {_show(v)}")
            kw[k] = float(v)
    if "rotor_radius" not in kw:
        if rotor_radius is None:
            raise ScenarioError(
                f"{key}.rotor_radius: missing key (the vehicle is no preset with a known rotor radius) [m]"
            )
        kw["rotor_radius"] = rotor_radius
    try:
        return GroundEffect(**kw)
    except VehicleError as exc:
        raise ScenarioError(f"{key}.{exc}") from None


def parse_flown_realism(table: Any, dt: float, flown: Vehicle) -> Realism:
    """A ``[realism]`` table for the vehicle ``flown`` (the plant's): :func:`parse_realism` with its
    rotor radius (the ground effect's default) and aerodynamics (wind without ``drag``), refusing a
    rotor lag beside a rotor model (whose motors lag by ``tau_m``) and a ground effect without one.
    The vehicle's own rotor limits are the caller's to apply where the table gives none."""
    realism = parse_realism(table, dt, rotor_radius=PRESET_ROTOR_RADIUS.get(flown.preset), aero=flown.aero is not None)
    if realism.rotor_lag > 0 and flown.rotor is not None:
        raise ScenarioError(
            "realism.rotor_lag: the vehicle has a rotor model, whose motors lag by [vehicle.rotor] tau_m; "
            "leave rotor_lag out (or set tau_m)"
        )
    if realism.ground_effect is not None and flown.rotor is None:
        raise ScenarioError(
            "realism.ground_effect: the ground effect scales the rotors' thrust k_eta omega^2; add [vehicle.rotor] "
            "to the scenario (an empty table takes a preset's constants)"
        )
    return realism


def parse_realism(
    value: Any, dt: float, key: str = "realism", rotor_radius: float | None = None, aero: bool = False
) -> Realism:
    """Validate a ``[realism]`` table (see :class:`~quadfl.scenario.realism.Realism`); every toggle is optional.

    ``rotor_radius`` [m]: the plant vehicle's (its preset's), the ground effect's default; ``aero``:
    whether the plant has aerodynamics (then wind needs no lumped ``drag``)."""
    value = _table(value, key, _REALISM_KEYS)
    limits = None
    if "rotor_limits" in value:
        lim = _vector(value["rotor_limits"], f"{key}.rotor_limits", 2)
        if not lim[0] < lim[1]:
            raise ScenarioError(f"{key}.rotor_limits: need f_min < f_max, got {lim.tolist()}")
        limits = (float(lim[0]), float(lim[1]))
    lag = _nonnegative(value.get("rotor_lag", 0.0), f"{key}.rotor_lag")
    noise = _table(value.get("noise", {}), f"{key}.noise", _NOISE_KEYS)
    sp, sv, sa, sw = (_nonnegative(noise.get(k, 0.0), f"{key}.noise.{k}") for k in _NOISE_KEYS)
    noise_std = (sp, sv, sa, sw)
    control_dt = None
    if "control_dt" in value:
        control_dt = _positive(value["control_dt"], f"{key}.control_dt")
        _check_control_dt(control_dt, dt, f"{key}.control_dt")
    wind = _table(value.get("wind", {}), f"{key}.wind", _WIND_KEYS)
    wind_velocity = tuple(_vector(wind.get("velocity", [0.0, 0.0, 0.0]), f"{key}.wind.velocity").tolist())
    gust_std = _nonnegative(wind.get("gust_std", 0.0), f"{key}.wind.gust_std")
    gust_time = _positive(wind.get("gust_time", 1.0), f"{key}.wind.gust_time")
    drag = _nonnegative(wind.get("drag", 0.0), f"{key}.wind.drag")
    if drag == 0 and (any(wind_velocity) or gust_std > 0) and not aero:
        raise ScenarioError(
            f"{key}.wind.drag: wind acts through drag (or a vehicle's [vehicle.aero]); give drag > 0 [N s^2/m^2] (e.g. 0.05)"
        )
    seed = value.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{key}.seed: expected a non-negative integer, got {seed!r}")
    latency = _latency(value, dt, control_dt, key)
    ground = (
        _ground_effect(value["ground_effect"], rotor_radius, f"{key}.ground_effect")
        if "ground_effect" in value
        else None
    )
    imu = fix = estimator = None
    if any(k in value for k in ("imu", "fix", "estimator")):
        from quadfl.scenario.sensors import parse_sensors

        imu, fix, estimator = parse_sensors(value, dt, key)
    return Realism(
        rotor_limits=limits,
        rotor_lag=lag,
        noise_std=noise_std,
        control_dt=control_dt,
        wind_velocity=wind_velocity,
        gust_std=gust_std,
        gust_time=gust_time,
        drag=drag,
        seed=seed,
        latency=latency,
        ground_effect=ground,
        imu=imu,
        fix=fix,
        estimator=estimator,
    )


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package (``quadfl/builtin_scenarios/*.toml``)."""
    return sorted(
        p.name[:-5] for p in resources.files("quadfl.builtin_scenarios").iterdir() if p.name.endswith(".toml")
    )


def load_scenario(name_or_path: str | Path, *, controller: str | None = None) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path.

    ``controller``: the controller that will fly it instead of the file's ``[controller]`` (a registry
    name or FILE.py:CLASS, ``quadfl run --controller``): a file without ``gains`` is refused only when
    that controller uses them (see :func:`parse_scenario`)."""
    key = str(name_or_path)
    if key in builtin_names():
        res = resources.files("quadfl.builtin_scenarios") / f"{key}.toml"
        source = f"built-in scenario {key!r}"
        return parse_scenario(loads_toml(res.read_text(), source), source, None, flown_controller=controller)
    path = Path(key)
    try:
        is_file = path.is_file()
    except (OSError, ValueError) as exc:  # a name too long for the file system, a NUL byte
        raise ScenarioError(f"scenario: cannot read {key[:80]!r}: {getattr(exc, 'strerror', None) or exc}") from None
    if not is_file:
        hint = "" if key.endswith(".toml") else f" (built-ins: {', '.join(builtin_names())})"
        raise ScenarioError(f"scenario: no such file or built-in scenario {key!r}{hint}")
    return parse_scenario(read_toml(path, "scenario"), key, path.resolve().parent, flown_controller=controller)


def parse_controller_options(items: Sequence[str] | None, option: str = "--controller-option") -> dict[str, Any]:
    """``KEY=VALUE`` strings (``--controller-option``, repeatable; a later KEY wins) as keyword arguments.

    VALUE is a TOML value (``3``, ``1e-6``, ``[1, 2, 3]``, ``true``, ``"text"``, ``{a = 1}``); a bare
    word (``exact``, ``se3``) is taken as that string. Anything else is one line naming KEY.
    """
    import re

    from quadfl.control.loader import ControllerError

    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ControllerError(f"{option}: expected KEY=VALUE, got {item!r}")
        check_option_name(key, f"{option} {key}")
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.+-]*", text) and text not in ("true", "false", "inf", "nan"):
            out[key] = text  # a bare word
            continue
        try:
            out[key] = loads_toml(f"v = {text}", f"{option} {key}", option)["v"]
        except QuadflError:
            raise ControllerError(
                f'{option} {key}: {text!r} is not a value (a number, [list], true/false, "string" or bare word)'
            ) from None
    return out
