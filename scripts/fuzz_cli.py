"""Hostile inputs through the whole ``quadfl`` command: every outcome must be honest.

Each case is one command line (``run``, ``check``, ``render``, ``sweep``) over a file this script
writes with one mutation of a valid input: a ``[vehicle]`` table, an MJCF attribute or element, an
``[initial]`` table, a waypoint table, a saved log, a sweep spec, a command-line option or a TOML
file itself. The case runs in a forked child (``quadfl.cli.main`` in-process, so 800 cases take
minutes, not an interpreter start each) with a wall-clock limit and an address-space limit, and its
outcome is classified:

* ``ok``: exit 0 with no traceback and, for ``run``, a saved log whose numbers are all finite;
* ``failed``: exit 1 with a ``quadfl: run failed:`` reason (a run that stopped midway);
* ``error``: exit 2 with exactly one stderr line, ``quadfl: error: ...``;
* anything else is a finding: ``traceback``, ``hang`` (over the time limit), ``oom`` (a
  MemoryError or a kill), ``noisy`` (exit 2 with more than the one line, e.g. a warning first),
  ``nonfinite`` (exit 0 with NaN/inf in the log).

    python scripts/fuzz_cli.py --cases 800 --seed 0            # table of family x outcome
    python scripts/fuzz_cli.py --family mjcf --cases 100 -v    # one family, print each finding

Exit status 1 when any finding is left, so a CI job can run a short fuzz.
"""

from __future__ import annotations

import argparse
import copy
import io
import json
import math
import os
import random
import resource
import signal
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
XFRAME = ROOT / "examples" / "vehicles" / "xframe.xml"

HOSTILE_NUMBERS = [
    0.0,
    -0.0,
    -1.0,
    1e-300,
    5e-324,
    1e-16,
    1e308,
    1.7976931348623157e308,
    -1e308,
    math.inf,
    -math.inf,
    math.nan,
    1e30,
    3.0,
    30.0,
    90.0,
    1e9,
]
HOSTILE_OTHER = ["x", "", [], [1.0, 2.0], True, {"a": 1}, [[1.0], [2.0, 3.0]], "1e308", [math.nan] * 3]
HOSTILE_XML = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "1e-300",
    "0",
    "-1",
    "abc",
    "1 2",
    "",
    "0 0 0 0 0 0 0 0 0 0",
    "nan nan nan",
    "1e308 1e308 1e308",
    "5e-324",
]


# ---- a minimal TOML writer (tomllib reads only) ---------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int,)) and not isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    lines, tables = [], []
    for k, v in data.items():
        (tables if isinstance(v, dict) and k not in ("vary_inline",) else lines).append((k, v))
    out = [f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in lines]
    for k, v in tables:
        out.append(f"\n[{json.dumps(str(k))}]")
        for kk, vv in v.items():
            out.append(f"{json.dumps(str(kk))} = {_toml_value(vv)}")
    return "\n".join(out) + "\n"


def base_scenario(engine: str = "analytic") -> dict:
    return {
        "name": "fuzz",
        "duration": 0.05,
        "dt": 0.001,
        "engine": engine,
        "gains": "CG1",
        "initial": {"position": [0.0, 0.0, 1.0]},
        "reference": {"x": "0.1*t", "y": "0", "z": "1", "yaw": "0"},
    }


def _mutate_value(rng: random.Random, value):
    if rng.random() < 0.7:
        v = rng.choice(HOSTILE_NUMBERS)
        if isinstance(value, list) and value and rng.random() < 0.6:
            value = copy.deepcopy(value)
            flat = value
            while isinstance(flat, list) and flat and isinstance(flat[0], list):
                flat = rng.choice(flat)
            if isinstance(flat, list) and flat:
                flat[rng.randrange(len(flat))] = v
                return value
        return v
    return copy.deepcopy(rng.choice(HOSTILE_OTHER))


# ---- families -------------------------------------------------------------------------------------
VEHICLE_TABLES = [
    {
        "mass": 1.2,
        "inertia": [0.01, 0.012, 0.02],
        "arm_length": 0.2,
        "c": 0.02,
        "frame": "x",
        "rotor_limits": [0.0, 8.0],
    },
    {"preset": "crazyflie"},
    {"preset": "iris"},
    {
        "mass": 1.5,
        "inertia": [[0.03, 0.001, 0.0], [0.001, 0.03, 0.0], [0.0, 0.0, 0.05]],
        "c": 0.06,
        "rotor_positions": [[0.13, -0.22, 0.0], [-0.13, -0.2, 0.0], [-0.13, 0.2, 0.0], [0.13, 0.22, 0.0]],
        "rotor_spin": [-1, 1, -1, 1],
        "com": [0.0, 0.0, 0.01],
    },
]
VEHICLE_KEYS = [
    "mass",
    "inertia",
    "arm_length",
    "c",
    "frame",
    "rotor_limits",
    "com",
    "rotor_positions",
    "rotor_spin",
    "preset",
    "gravity",
    "name",
]


def case_vehicle(rng: random.Random, tmp: Path):
    data = base_scenario(rng.choice(["analytic", "mujoco"]))
    table = copy.deepcopy(rng.choice(VEHICLE_TABLES))
    for _ in range(rng.choice([1, 1, 1, 2])):
        key = rng.choice(VEHICLE_KEYS)
        table[key] = _mutate_value(rng, table.get(key, 1.0))
    data["vehicle"] = table
    if rng.random() < 0.3:
        data["plant"] = {"mass": _mutate_value(rng, 1.0) if rng.random() < 0.5 else 2.2}
    path = tmp / "scenario.toml"
    path.write_text(to_toml(data))
    cmd = rng.choice(["run", "run", "check"])
    return [cmd, str(path)] + (["--out", str(tmp / "log.npz")] if cmd == "run" else [])


def _mutate_mjcf(rng: random.Random) -> str:
    tree = ET.parse(XFRAME)
    root = tree.getroot()
    kind = rng.random()
    if kind < 0.55:  # one attribute set to a hostile value
        targets = [(el, a) for el in root.iter() for a in el.attrib if a not in ("name", "site", "type", "model")]
        el, attr = rng.choice(targets)
        el.set(attr, rng.choice(HOSTILE_XML))
    elif kind < 0.85:  # one element whose physics the analytic plant lacks, or a huge model
        body = root.find(".//body[@name='frame']")
        extra = rng.choice(
            [
                "weld",
                "refsite",
                "tendon",
                "joint",
                "gravcomp",
                "replicate",
                "nested",
                "mesh",
                "biastype",
                "dyntype",
                "connect",
            ]
        )
        if extra == "weld":
            ET.SubElement(ET.SubElement(root, "equality"), "weld", body1="frame")
        elif extra == "connect":
            ET.SubElement(ET.SubElement(root, "equality"), "connect", body1="frame", anchor="0 0 0")
        elif extra == "refsite":
            ET.SubElement(body, "site", name="ref", pos="0 0 0", euler="0 0 90")
            for act in root.find("actuator"):
                act.set("refsite", "ref")
        elif extra == "tendon":
            child = ET.SubElement(body, "body", name="pend", pos="0 0 -0.1")
            ET.SubElement(child, "joint", name="hinge", type="hinge")
            ET.SubElement(child, "geom", type="sphere", size="0.01", mass="0.01")
            ET.SubElement(
                ET.SubElement(ET.SubElement(root, "tendon"), "fixed", name="t"), "joint", joint="hinge", coef="1"
            )
        elif extra == "joint":
            child = ET.SubElement(body, "body", name="pend", pos="0 0 -0.1")
            ET.SubElement(child, "joint", name="hinge", type="hinge")
            ET.SubElement(child, "geom", type="sphere", size="0.01", mass="0.05")
        elif extra == "gravcomp":
            body.set("gravcomp", "1")
        elif extra == "replicate":
            rep = ET.SubElement(
                root.find("worldbody"), "replicate", count=str(rng.choice([30000, 100000])), offset="0.01 0 0"
            )
            ET.SubElement(rep, "geom", type="sphere", size="0.001", contype="0", conaffinity="0")
        elif extra == "nested":
            outer = ET.SubElement(root.find("worldbody"), "replicate", count="1000", offset="0.01 0 0")
            inner = ET.SubElement(outer, "replicate", count="1000", offset="0 0.01 0")
            ET.SubElement(inner, "geom", type="sphere", size="0.001", contype="0", conaffinity="0")
        elif extra == "mesh":
            ET.SubElement(ET.SubElement(root, "asset"), "mesh", name="m", file="nowhere")
            ET.SubElement(body, "geom", type="mesh", mesh="m", mass="0")
        elif extra == "biastype":
            root.find("actuator")[0].set("biastype", "affine")
            root.find("actuator")[0].set("biasprm", "0 -1 0")
        elif extra == "dyntype":
            root.find("actuator")[0].set("dyntype", "integrator")
    else:  # structure: remove or duplicate a piece
        act = root.find("actuator")
        if rng.random() < 0.5 and len(act):
            act.remove(rng.choice(list(act)))
        else:
            act.append(copy.deepcopy(act[0]))
            act[-1].set("name", "m5")
    return ET.tostring(root, encoding="unicode")


def case_mjcf(rng: random.Random, tmp: Path):
    (tmp / "v.xml").write_text(_mutate_mjcf(rng))
    data = base_scenario(rng.choice(["analytic", "mujoco"]))
    data["vehicle"] = {"mjcf": "v.xml"}
    (tmp / "scenario.toml").write_text(to_toml(data))
    if rng.random() < 0.3:
        return ["run", "sim1", "--duration", "0.05", "--vehicle", str(tmp / "v.xml")]
    return [rng.choice(["run", "check"]), str(tmp / "scenario.toml")]


INITIAL_KEYS = ["position", "velocity", "attitude", "attitude_rate", "attitude_deg", "quaternion", "body_rate"]


def case_initial(rng: random.Random, tmp: Path):
    data = base_scenario(rng.choice(["analytic", "mujoco"]))
    key = rng.choice(INITIAL_KEYS)
    base = [1.0, 0.0, 0.0, 0.0] if key == "quaternion" else [0.0, 0.0, 0.0]
    data["initial"][key] = _mutate_value(rng, base) if rng.random() < 0.8 else [30.0, 0.0, 0.0]
    if rng.random() < 0.2:  # a top-level key mutated or misspelt
        data[rng.choice(["duration", "dt", "gains", "engine", "durration", "gain"])] = _mutate_value(rng, 1.0)
    (tmp / "scenario.toml").write_text(to_toml(data))
    return ["run", str(tmp / "scenario.toml"), "--out", str(tmp / "log.npz")]


def case_waypoints(rng: random.Random, tmp: Path):
    data = base_scenario(rng.choice(["analytic", "mujoco"]))
    n = rng.choice([2, 3, 6, 20, 200, 5000, 20000])
    rows = [[3.0 * i, math.sin(i), math.cos(i), 1.0 + 0.1 * i % 1, 0.05 * i] for i in range(n)]
    r = rng.random()
    if r < 0.5:
        row = rng.choice(rows)
        row[rng.randrange(5)] = rng.choice(HOSTILE_NUMBERS)
    elif r < 0.6:
        rows[rng.randrange(n)] = rng.choice(HOSTILE_OTHER)
    elif r < 0.7:
        rows = [[i * 1e-300, 0.0, 0.0, 1.0, 0.0] for i in range(n)]
    elif r < 0.8:
        rows = [[3.0 * i, 1e308 * (-1) ** i, 0.0, 1.0, 0.0] for i in range(n)]
    data["reference"] = {"method": rng.choice(["min-snap"] * 6 + ["min-jerk", "x"]), "waypoints": rows}
    if rng.random() < 0.3:
        data["reference"]["end"] = [[1.0, 0.0, 0.0, 0.0]] * 3  # a course that does not end at rest
        data["duration"] = 3.0 * (n - 1) + rng.choice([0.0, 1.0])
    data["initial"]["position"] = [0.0, 1.0, 1.0]
    (tmp / "scenario.toml").write_text(to_toml(data))
    extra = ["--duration", rng.choice(["0.05", "1e6"])] if rng.random() < 0.3 else []
    return [rng.choice(["run", "check"]), str(tmp / "scenario.toml")] + extra


def case_log(rng: random.Random, tmp: Path, base_log: Path):
    import numpy as np

    with np.load(base_log, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    md = json.loads(str(arrays["metadata"]))
    r = rng.random()
    if r < 0.35:
        arrays["t"] = arrays["t"].copy()
        arrays["t"][-1] = rng.choice([1e5, 1e9, 1e300, math.inf, math.nan, -1.0, 0.0])
    elif r < 0.55:
        name = rng.choice(["position", "attitude", "ref_position", "rotor_forces", "velocity"])
        a = arrays[name].astype(float).copy()
        a.flat[rng.randrange(a.size)] = rng.choice(HOSTILE_NUMBERS)
        if rng.random() < 0.5:
            a[:] = rng.choice([1e308, -1e308, math.nan])
        arrays[name] = a
    elif r < 0.75:
        md.setdefault("reference", {})
        md["reference"] = rng.choice(
            [
                {"waypoints": [1, 2, 3]},
                {"waypoints": "abc"},
                {"waypoints": [[0, 1], [1, 2, 3]]},
                {"waypoints": [[0, 0, 0, 1, 0], ["a", 0, 0, 1, 0]]},
                "x",
                [1, 2],
                None,
                {"type": "waypoints", "waypoints": [[0, 0, 0, 1, 0]] * 3},
            ]
        )
    elif r < 0.85:
        del arrays[rng.choice([k for k in arrays if k != "metadata"])]
    else:
        name = rng.choice([k for k in arrays if k != "metadata"])
        arrays[name] = rng.choice([np.zeros((0,)), np.zeros((3, 7, 2)), np.array(["x"] * 3)])
    if "metadata" in arrays:
        arrays["metadata"] = np.array(json.dumps(md))
    path = tmp / "bad.npz"
    np.savez(path, **arrays)
    plot = ["--plot", str(tmp / "plots")] if rng.random() < 0.3 else []  # the figures of a hostile log too
    return ["render", str(path), "--video", str(tmp / "v.mp4"), "--size", "320x240", "--fps", "5"] + plot


SWEEP_KEYS = [
    "plant.mass",
    "plant.Ixx",
    "plant.Izz",
    "plant.Ixy",
    "plant.arm_length",
    "plant.c",
    "plant.inertia_scale",
    "realism.rotor_limits.max",
    "realism.rotor_lag",
    "realism.noise.position",
    "initial.position.x",
    "plant.mas",
    "realism.wind.velocity.x",
    "realism.seed",
]


def case_sweep(rng: random.Random, tmp: Path):
    spec = {
        "scenario": rng.choice(["sim1", "crazyflie-step", "iris-step", "suite-waypoints"]),
        "n": 4,
        "duration": 0.05,
        "seed": 1,
    }
    key = rng.choice(SWEEP_KEYS)
    lo, hi = rng.choice(
        [(0.9, 1.1), (0.9, 1.1), (0.9, 1.1), (5.0, 6.0), (100.0, 200.0), (-1.0, 1.0), (0.0, 1e308), (math.nan, 1.0)]
    )
    dist = rng.choice(
        [
            {"uniform": [lo, hi]},
            {"uniform": [lo, hi]},
            {"normal": [lo, abs(hi)]},
            {"list": [lo, hi]},
            {"uniform": [hi, lo]},
            {"uniform": "x"},
            {"beta": [1, 2]},
            {"uniform": [lo]},
        ]
    )
    spec["vary"] = {key: dist}
    if rng.random() < 0.2:
        spec[rng.choice(["n", "duration", "chunk", "band", "seed"])] = _mutate_value(rng, 1.0)
    if rng.random() < 0.1:
        spec["scenario"] = "examples/xframe-mjcf.toml"
    (tmp / "spec.toml").write_text(to_toml(spec))
    return ["sweep", str(tmp / "spec.toml"), "--out", str(tmp / "out"), "--no-plots", "--quiet", "--threads", "1"]


def case_options(rng: random.Random, tmp: Path):
    bad = ["0", "-1", "nan", "inf", "1e-300", "1e308", "x", "", "1e-9"]
    r = rng.random()
    if r < 0.4:
        return ["run", "sim1", "--duration", rng.choice(bad + ["0.05"]), "--dt", rng.choice(bad + ["0.001"])]
    if r < 0.6:
        return [
            "run",
            "sim1",
            "--duration",
            "0.05",
            "--video",
            str(tmp / "v.mp4"),
            "--size",
            rng.choice(["0x0", "1x1", "99999x99999", "321x241", "abc", "-2x4", "640x480"]),
            "--fps",
            rng.choice(bad + ["5"]),
        ]
    if r < 0.8:
        return [
            "run",
            "sim1",
            "--duration",
            "0.05",
            "--controller",
            rng.choice(["nope", "x.py:Y", "se3", "pid", ":"]),
            "--controller-option",
            rng.choice(["k=1", "=", "k", "gain=nan", "k_p=[1,2,3]"]),
        ]
    return ["sweep", "nowhere.toml", "--out", str(tmp / "o"), "--scheduler", rng.choice(["tcp://127.0.0.1:1", "x", ""])]


def case_toml(rng: random.Random, tmp: Path):
    path = tmp / "scenario.toml"
    r = rng.random()
    if r < 0.3:
        depth = rng.choice([1000, 200_000])
        path.write_text("x = " + "[" * depth + "]" * depth + "\n")
    elif r < 0.5:
        path.write_bytes(b"\xff\xfe\x00garbage\x80")
    elif r < 0.7:
        path.write_text("name = 'x'\n" + "# " + "a" * (60 << 20) + "\n")
    else:
        base = to_toml(base_scenario())
        cut = rng.randrange(len(base))
        path.write_text(base[:cut] + rng.choice(["[", "=", '"', "]]", "\x00", "[vehicle]\n[vehicle]\n"]) + base[cut:])
    return [rng.choice(["run", "check"]), str(path)]


EFFECT_KEYS = {
    "rotor": ["k_eta", "k_m", "tau_m", "rotor_speed_min", "rotor_speed_max", "k_et"],
    "aero": ["c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_flap", "k_h", "kd"],
    "ground_effect": ["floor_height", "rotor_radius", "min_height_ratio", "floor"],
    "imu": ["rate", "gyro_noise", "gyro_bias_walk", "accel_noise", "accel_bias_walk", "gyro_bias_std"],
    "fix": ["rate", "position_noise", "attitude_noise"],
    "estimator": ["kind", "gain"],
}


def case_effects(rng: random.Random, tmp: Path):
    """The plant-effect tables: [vehicle.rotor], [vehicle.aero], latency, ground effect, IMU, fix, estimator."""
    data = base_scenario(rng.choice(["analytic", "mujoco", "mujoco"]))
    data["vehicle"] = {"preset": rng.choice(["hummingbird", "crazyflie", "iris", "paper"])}
    realism: dict = {}
    if rng.random() < 0.7:
        data["vehicle"]["rotor"] = {}
    if rng.random() < 0.6:
        data["vehicle"]["aero"] = {}
    if rng.random() < 0.4:
        realism["ground_effect"] = {}
    if rng.random() < 0.4:
        realism["latency"] = rng.choice([0.002, 0.01, 0.0015, -1.0, 1e9, float("nan"), "x"])
    if rng.random() < 0.3:
        realism.update(imu={}, fix={}, estimator={"kind": rng.choice(["ekf", "complementary", "kalman"])})
    if rng.random() < 0.3:
        realism["wind"] = {"velocity": [2.0, 0.0, 0.0], "gust_std": 0.5}
    for _ in range(rng.choice([1, 1, 2, 3])):
        table = rng.choice(sorted(EFFECT_KEYS))
        key = rng.choice(EFFECT_KEYS[table])
        holder = data["vehicle"] if table in ("rotor", "aero") else realism
        holder.setdefault(table, {})[key] = _mutate_value(rng, 1.0) if rng.random() < 0.8 else 0.01
    data["realism"] = realism
    path = tmp / "scenario.toml"
    path.write_text(to_toml_nested(data))
    cmd = rng.choice(["run", "run", "check"])
    return [cmd, str(path)] + (["--out", str(tmp / "log.npz"), "--quiet"] if cmd == "run" else [])


def to_toml_nested(data: dict, prefix: str = "") -> str:
    """TOML with nested tables as [a.b] headers."""
    lines = [f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{prefix}.{json.dumps(str(k))}" if prefix else json.dumps(str(k))
            lines.append(f"\n[{name}]")
            lines.append(to_toml_nested(v, name))
    return "\n".join(lines) + "\n"


# ---- the family registry ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Context:
    """What a case generator may use besides its generator and folder: files made once per fuzz run."""

    root: Path
    base_log: Path


Generator = Callable[[random.Random, Path, Context], list[str]]
FAMILIES: dict[str, Generator] = {}
"""name -> generator(rng, tmp, ctx) returning one ``quadfl`` command line; add one with :func:`family`."""


def family(name: str, needs_context: bool = False):
    """Register a case generator under ``name``: ``gen(rng, tmp)``, or ``gen(rng, tmp, ctx)`` with
    ``needs_context`` (a :class:`Context`: the base log, the run's folder)."""

    def register(gen):
        FAMILIES[name] = gen if needs_context else (lambda rng, tmp, ctx: gen(rng, tmp))
        return gen

    return register


family("vehicle")(case_vehicle)
family("effects")(case_effects)
family("mjcf")(case_mjcf)
family("initial")(case_initial)
family("waypoints")(case_waypoints)
family("log", needs_context=True)(lambda rng, tmp, ctx: case_log(rng, tmp, ctx.base_log))
family("sweep")(case_sweep)
family("options")(case_options)
family("toml")(case_toml)


# ---- campaigns, formulas and the plant-effect tables -----------------------------------------------
HUGE_INT = 10**400  # a TOML integer beyond float64 (tomllib keeps it a Python int)
HOSTILE_EFFECT = [*HOSTILE_NUMBERS, HUGE_INT, -HUGE_INT, 1e-320, -1e-320, 2**70, 1e7, 1.0000001e7, "1e3", True]

SCENARIO_SMALL = {
    "name": "fz",
    "duration": 0.1,
    "dt": 0.005,
    "gains": "CG1",
    "initial": {"position": [0.0, 0.0, 1.0]},
    "reference": {"x": "0.1*t", "y": "0", "z": "1", "yaw": "0"},
}


def _hostile(rng: random.Random, typical: float):
    """A hostile number (or a wrong type) most of the time, else a typical value."""
    r = rng.random()
    if r < 0.55:
        return rng.choice(HOSTILE_EFFECT)
    if r < 0.75:
        return copy.deepcopy(rng.choice(HOSTILE_OTHER))
    return typical


SIGNALS = ["t", "e_p", "e_x", "e_y", "e_z", "e_psi", "e_yaw", "tilt", "omega", "speed", "z", "f1", "f4_applied"]
SIGNALS += ["f_min", "f_max", "u", "saturated", "sat_time"]
BAD_SIGNALS = ["e_q", "E_P", "f5", "p", "__import__", "os", "e_p.real", "t()", "ê_p"]
NUMBERS = ["1", "0", "-1", "0.5", "5", "60", "1e308", "1e309", "1e-320", "5e-324", "1e308 * 10", "1 / 0", "0 / 0"]
NUMBERS += ["(t - t)", str(HUGE_INT), "1e400", "-1e308", "nan", "inf", "1_000", "0x10", "1e", ".5", "5.", "--1"]
UNITS = ["", "", "", " cm", " mm", " m", " deg", " rad", " s", " ms", " N", " furlong", " cm cm", " km", " %"]
WINDOWS = ["", "", "[0, end]", "[0, 1e308]", "[1 ms, 2 ms]", "[5, 1]", "[-1, 2]", "[0, 1e309]", "[nan, 1]"]
WINDOWS += ["[end, end]", "[0.001, 0.002]", "[0, 0]", "[1e-320, 1]", f"[0, {HUGE_INT}]", "[0, 1 / 0]", "[0.05, end]"]
WINDOWS += ["[0, 20]", "[1 cm, 2 cm]", "[0 s, 50 ms]", "[0]", "[a, b]", "[0, end + 1]"]
COMPARISONS = ["<=", "<", ">=", ">", "==", "!=", "=", "=<"]


def _term(rng: random.Random, depth: int) -> str:
    r = rng.random()
    if depth <= 0 or r < 0.35:
        return rng.choice(SIGNALS) if rng.random() < 0.9 else rng.choice(BAD_SIGNALS)
    if r < 0.6:
        return rng.choice(NUMBERS) + rng.choice(UNITS)
    if r < 0.85:
        op = rng.choice(["+", "-", "*", "/", "/", "**", "%"] if rng.random() < 0.1 else ["+", "-", "*", "/"])
        return f"{_term(rng, depth - 1)} {op} {_term(rng, depth - 1)}"
    if r < 0.95:
        return f"abs({_term(rng, depth - 1)})"
    return f"({_term(rng, depth - 1)})"


def _formula(rng: random.Random, depth: int) -> str:
    r = rng.random()
    if depth <= 0 or r < 0.3:
        return f"{_term(rng, 2)} {rng.choice(COMPARISONS)} {_term(rng, 2)}"
    if r < 0.55:
        return f"{rng.choice(['always', 'eventually'])}{rng.choice(WINDOWS)} ({_formula(rng, depth - 1)})"
    if r < 0.65:
        return f"({_formula(rng, depth - 1)}) until{rng.choice(WINDOWS)} ({_formula(rng, depth - 1)})"
    if r < 0.85:
        op = rng.choice(["and", "or", "implies"])
        return f"({_formula(rng, depth - 1)}) {op} ({_formula(rng, depth - 1)})"
    return f"not ({_formula(rng, depth - 1)})"


def hostile_formula(rng: random.Random) -> str:
    """An STL formula string: random over the grammar with hostile atoms, or a pathological shape."""
    r = rng.random()
    if r < 0.12:  # deep nesting
        k = rng.choice([50, 200, 1000, 10000])
        op = rng.choice(["always (", "not (", "(", "eventually[0, 1] ("])
        return op * k + "e_p <= 1 m" + ")" * k
    if r < 0.17:  # long, flat
        return " and ".join(["e_p <= 1 m"] * rng.choice([1000, 100000]))
    if r < 0.22:  # a long arithmetic chain
        return "e_p" + " + e_p" * rng.choice([1000, 50000]) + " <= 1"
    if r < 0.3:  # the reported shapes, with a twist
        return rng.choice(
            [
                "always[0, 1e308](e_p <= 1)",
                "always(e_p <= 1 / 0)",
                "e_p <= 1e308 * 10",
                "always[1 ms, 2 ms](e_p <= 1 mm)",
                "always(e_p / (t - t) <= 1)",
                "eventually[0, 1e-320](e_p <= 1)",
                "always(e_p * 1e308 * 1e308 <= 1)",
                "always(-(e_p) <= 1)",
                "always[20, 30](e_p <= 1)",
                "",
                "   ",
                "e_p",
                "always",
                "always (e_p <= 1 m",
                "e_p <= 1 m)",
            ]
        )
    return _formula(rng, rng.choice([1, 2, 3, 4]))


def _requirement(rng: random.Random, formula: str | None = None) -> dict:
    req: dict = {"name": "r", "formula": formula if formula is not None else hostile_formula(rng)}
    if rng.random() < 0.15:  # a hostile name or description
        req["name"] = rng.choice(["a/b", "", "../x", "a" * 300, "x\ny", " ", "CON", "r", 3])
    if rng.random() < 0.05:
        req[rng.choice(["formula", "name"])] = _mutate_value(rng, "x")
    return req


def _campaign_files(tmp: Path, campaign: dict, scenario: dict | None = None) -> Path:
    if scenario is not None:
        (tmp / "s.toml").write_text(to_toml_nested(scenario))
    path = tmp / "c.toml"
    path.write_text(to_toml_campaign(campaign))
    return path


def to_toml_campaign(data: dict) -> str:
    """TOML of a campaign: top-level keys, [tables] (one level of nesting as inline tables) and
    ``requirement`` as [[requirement]] array tables."""
    reqs = data.get("requirement")
    body = {k: v for k, v in data.items() if k != "requirement"}
    text = to_toml_nested(body)
    if isinstance(reqs, list) and all(isinstance(r, dict) for r in reqs):
        for r in reqs:
            text += "\n[[requirement]]\n" + "\n".join(f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in r.items())
            text += "\n"
    elif reqs is not None:
        text = f"requirement = {_toml_value(reqs)}\n" + text
    return text


def _verify_argv(tmp: Path, path: Path, rng: random.Random | None = None) -> list[str]:
    out = str(tmp / "out")
    argv = ["verify", str(path), "--out", out, "--quiet", "--threads", "1"]
    if rng is not None and rng.random() < 0.15:  # hostile output paths
        r = rng.random()
        if r < 0.3:
            argv += ["--junit", rng.choice(["/dev/full", str(tmp), "/nonexistent/dir/j.xml", str(tmp / "out")])]
        elif r < 0.6:
            argv[3] = rng.choice(["/dev/full", "/dev/null", "/proc/version", str(tmp / "c.toml")])
        else:
            (tmp / "file").write_text("x")
            argv[3] = str(tmp / "file" / "sub")
    return argv


def _base_campaign(rng: random.Random) -> dict:
    return {
        "name": "fz",
        "controllers": rng.choice([["paper"], ["paper", "se3"], ["se3"]]),
        "scenarios": rng.choice([["s.toml"], ["sim1"], ["hummingbird-aero-circle"], ["s.toml", "iris-step"]]),
        "duration": 0.1,
        "dt": 0.005,
        "envelope": {"plant.mass": {"uniform": [0.9, 1.1]}} if rng.random() < 0.5 else {},
        "requirement": [{"name": "hold", "formula": "always (e_p <= 1 m)"}],
        "search": {"method": rng.choice(["random", "falsify", "monte-carlo", "nominal"]), "budget": 4, "seed": 0},
    }


@family("campaign")
def case_campaign(rng: random.Random, tmp: Path):
    """A verify campaign with one mutation: a top-level key, a requirement, the envelope, the search
    settings or the output paths."""
    data = _base_campaign(rng)
    if not data["envelope"] and data["search"]["method"] in ("random", "falsify"):
        data["envelope"] = {"realism.wind.drag": {"uniform": [0.0, 0.05]}}
    r = rng.random()
    if r < 0.2:  # a top-level key
        key = rng.choice(["name", "controllers", "scenarios", "duration", "dt", "description", "scenaros", "seed"])
        if key == "controllers":
            data[key] = rng.choice(
                [[], ["nope"], ["ctl.py:C"], [{"name": "paper", "options": {"k": 1}}], "paper", [3], ["paper"] * 50]
            )
        elif key == "scenarios":
            data[key] = rng.choice([[], ["nowhere.toml"], ["s.toml"] * 20, "s.toml", [1], ["/dev/zero"], ["../c.toml"]])
        else:
            data[key] = _mutate_value(rng, 0.1)
    elif r < 0.4:  # the requirements
        k = rng.choice([0, 1, 1, 2, 3])
        data["requirement"] = [_requirement(rng) for _ in range(k)] if rng.random() < 0.9 else _mutate_value(rng, [])
        if k >= 2 and rng.random() < 0.5:  # names that collide in a file name
            data["requirement"][0]["name"], data["requirement"][1]["name"] = "a/b", "a_b"
            data["requirement"][0]["formula"] = data["requirement"][1]["formula"] = "always (e_p <= 1 cm)"
    elif r < 0.65:  # the envelope
        name = rng.choice(_EFFECT_VARY + ["plant.mass", "plant.Ixx", "initial.position.x", "realism.seed", "x.y"])
        data["envelope"] = {name: _hostile_distribution(rng, name)}
        data["scenarios"] = [_scenario_for(rng, name)] if name in _EFFECT_VARY else data["scenarios"]
        if rng.random() < 0.2:
            data["envelope"] = _mutate_value(rng, {})
    elif r < 0.9:  # the search settings
        search = data["search"]
        key = rng.choice(["method", "budget", "seed", "worst-case", "population", "budgt"])
        if key == "method":
            search[key] = rng.choice(["cma", "", "FALSIFY", 3, "random"])
        elif key == "population":
            search[key] = rng.choice([0, 1, 2, 10000, 10001, 1000000000, HUGE_INT, -1, 2.5, "8", 1e308])
        elif key == "budget":
            search[key] = rng.choice([0, 1, -1, 2.5, 10_000_001, 1000000000, HUGE_INT, "4", math.nan, True])
        else:
            search[key] = _mutate_value(rng, 0)
    else:  # valid campaign, hostile outputs
        return _verify_argv(tmp, _campaign_files(tmp, data, SCENARIO_SMALL), rng)
    return _verify_argv(tmp, _campaign_files(tmp, data, SCENARIO_SMALL))


@family("formula")
def case_formula(rng: random.Random, tmp: Path):
    """An STL formula string: in a scenario's [[requirement]] (``quadfl run``/``check``) or a campaign's."""
    formula = hostile_formula(rng)
    scenario = copy.deepcopy(SCENARIO_SMALL)
    scenario["engine"] = rng.choice(["analytic", "mujoco"])
    scenario["dt"] = rng.choice([0.005, 0.01, 0.001])
    if rng.random() < 0.5:
        text = to_toml_nested(scenario) + "\n[[requirement]]\n" + f'name = "r"\nformula = {_toml_value(formula)}\n'
        (tmp / "scenario.toml").write_text(text)
        cmd = rng.choice(["run", "run", "check"])
        return [cmd, str(tmp / "scenario.toml")] + (["--out", str(tmp / "log.npz"), "--quiet"] if cmd == "run" else [])
    data = _base_campaign(rng)
    data["scenarios"] = ["s.toml"]
    data.pop("dt")
    data["requirement"] = [_requirement(rng, formula)]
    data["search"]["method"] = rng.choice(["nominal", "random"])
    if data["search"]["method"] == "random":
        data["envelope"] = {"plant.mass": {"uniform": [0.9, 1.1]}}
    return _verify_argv(tmp, _campaign_files(tmp, data, scenario))


_EFFECT_VARY = [f"plant.rotor.{k}" for k in ("k_eta", "k_m", "tau_m", "rotor_speed_max")]
_EFFECT_VARY += [f"plant.aero.{k}" for k in ("c_Dx", "k_d", "k_z", "k_flap", "k_h")]
_EFFECT_VARY += ["realism.latency", "realism.ground_effect.floor_height", "plant.c", "realism.wind.velocity.x"]
_EFFECT_VARY += ["realism.wind.drag", "realism.rotor_lag"]
_EFFECT_SCENARIOS = ["hummingbird-aero-circle", "crazyflie-motors", "iris-ground-effect", "sim1-latency", "sim1"]


_TYPICAL = {  # a plausible value of each drawn parameter (a draw around it should run)
    "plant.rotor.k_eta": 5.84e-6,
    "plant.rotor.k_m": 3.5e-7,
    "plant.rotor.tau_m": 0.02,
    "plant.rotor.rotor_speed_max": 1500.0,
    "plant.aero.k_d": 1.19e-4,
    "realism.latency": 0.01,
    "realism.ground_effect.floor_height": 0.0,
    "realism.wind.velocity.x": 2.0,
    "realism.wind.drag": 0.02,
    "realism.rotor_lag": 0.02,
    "plant.mass": 2.0,
}


def _scenario_for(rng: random.Random, name: str) -> str:
    """A built-in scenario whose plant can take ``name`` (mostly; else any)."""
    if rng.random() < 0.15:
        return rng.choice(_EFFECT_SCENARIOS)
    if name.startswith("plant.aero."):
        return "hummingbird-aero-circle"
    if name.startswith("plant.rotor.") or name == "realism.rotor_lag":
        return rng.choice(["crazyflie-motors", "iris-ground-effect", "hummingbird-aero-circle"])
    if name == "realism.ground_effect.floor_height":
        return "iris-ground-effect"
    return rng.choice(_EFFECT_SCENARIOS)


def _hostile_distribution(rng: random.Random, name: str = ""):
    if rng.random() < 0.35:  # a plausible draw: the case should run
        x = _TYPICAL.get(name, 0.01)
        return rng.choice([{"uniform": sorted([0.9 * x, 1.1 * x])}, {"list": [x, 1.05 * x]}])
    lo, hi = rng.choice(
        [
            (1e200, 1e300),
            (0.0, 1e308),
            (-1.0, 1.0),
            (1e-320, 1e-310),
            (0.0, HUGE_INT),
            (math.nan, 1.0),
            (0.0, 1e6),
            (1e6, 1e7),
            (0.0, 0.01),
            (0.9e-5, 1.1e-5),
            (0.001, 0.05),
            (-1e7, 1e7),
        ]
    )
    return rng.choice(
        [
            {"uniform": [lo, hi]},
            {"uniform": [lo, hi]},
            {"normal": [lo, abs(hi) if not isinstance(hi, float) or not math.isnan(hi) else 1.0]},
            {"list": [lo, hi]},
            {"list": [hi]},
            {"uniform": [hi, lo]},
            {"uniform": "x"},
        ]
    )


def _effect_tables(rng: random.Random, vehicle: dict, realism: dict) -> None:
    """One to three hostile values in [vehicle.rotor], [vehicle.aero] or the [realism] effect tables."""
    for _ in range(rng.choice([1, 1, 2, 3])):
        table = rng.choice(sorted(EFFECT_KEYS) + ["latency", "wind", "rotor_lag"])
        if table == "latency":
            realism[rng.choice(["latency", "latency_periods"])] = _hostile(rng, 0.01)
        elif table == "rotor_lag":
            realism["rotor_lag"] = _hostile(rng, 0.02)
        elif table == "wind":
            wind = realism.setdefault("wind", {})
            key = rng.choice(["velocity", "gust_std", "gust_time", "drag"])
            wind[key] = [_hostile(rng, 2.0), 0.0, 0.0] if key == "velocity" else _hostile(rng, 0.5)
        else:
            key = rng.choice(EFFECT_KEYS[table])
            holder = vehicle if table in ("rotor", "aero") else realism
            holder.setdefault(table, {})[key] = _hostile(rng, 0.01)


@family("plant")
def case_plant(rng: random.Random, tmp: Path):
    """The plant-effect tables ([vehicle.rotor], [vehicle.aero], [plant.rotor], [plant.aero], realism's
    effects) with huge, tiny, negative, non-finite and wrong-typed values: in a scenario file, as a
    sweep's draws and [realism] table, and as a campaign's envelope."""
    where = rng.choice(["scenario", "scenario", "sweep", "campaign"])
    if where == "scenario":
        data = base_scenario(rng.choice(["analytic", "mujoco", "mujoco"]))
        preset = rng.choice(["hummingbird", "crazyflie", "iris", "paper"])
        data["vehicle"] = {"preset": preset, "rotor": {}} if rng.random() < 0.8 else {"preset": preset}
        if rng.random() < 0.5:
            data["vehicle"]["aero"] = {}
        realism: dict = {}
        if rng.random() < 0.35:  # a [plant] of its own, whose tables take the hostile values
            data["plant"] = {"preset": rng.choice(["hummingbird", "crazyflie", "iris"]), "rotor": {}}
            if rng.random() < 0.5:
                data["plant"]["aero"] = {}
            if rng.random() < 0.2:
                data["plant"]["c"] = _hostile(rng, 0.01)
            _effect_tables(rng, data["plant"], realism)
        else:
            _effect_tables(rng, data["vehicle"], realism)
        if rng.random() < 0.3:
            realism["ground_effect"] = realism.get("ground_effect", {})
        data["realism"] = realism
        (tmp / "scenario.toml").write_text(to_toml_nested(data))
        cmd = rng.choice(["run", "run", "check"])
        return [cmd, str(tmp / "scenario.toml")] + (["--out", str(tmp / "log.npz"), "--quiet"] if cmd == "run" else [])
    name = rng.choice(_EFFECT_VARY)
    dist = _hostile_distribution(rng, name)
    scenario = _scenario_for(rng, name)
    realism = {}
    if rng.random() < 0.3:  # a [realism] table of the spec's own, checked with the vehicle
        _effect_tables(rng, {}, realism)
        realism = {k: v for k, v in realism.items() if k not in ("rotor", "aero")}
        if rng.random() < 0.5:
            realism = rng.choice([{"wind": {"velocity": [2.0, 0.0, 0.0]}}, {"ground_effect": {"floor_height": 0.0}}])
    if where == "sweep":
        spec: dict = {"scenario": scenario, "n": 4, "duration": 0.02, "seed": 1, "vary": {name: dist}}
        if realism:
            spec["realism"] = realism
        (tmp / "spec.toml").write_text(to_toml_nested(spec))
        return ["sweep", str(tmp / "spec.toml"), "--out", str(tmp / "out"), "--no-plots", "--quiet", "--threads", "1"]
    data = _base_campaign(rng)
    data.update(scenarios=[scenario], envelope={name: dist}, duration=0.05)
    data["search"].update(method=rng.choice(["random", "falsify", "monte-carlo"]), budget=4)
    return _verify_argv(tmp, _campaign_files(tmp, data))


FLIGHTS = ROOT / "tests" / "data" / "flights"
HOSTILE_CELLS = [
    "__import__('os')",
    "[1e999]",
    "[" * 5000 + "]" * 5000,
    "nan",
    "",
    "[1, 2",
    '["a", 1, 2]',
    "[true, 1, 2]",
    "[" + "1," * 20000 + "1]",
    "1e309",
    "[[1,2],[3,[4,[5,[6]]]]]",
    "\x00",
    "[-0.0, 0, 0]",
]
HOSTILE_EXPRESSIONS = [
    "__import__('os').system('true')",
    "x**x**x**x**x",
    "9**9**9",
    "lambda: 0",
    "t",
    "x.real",
    "(" * 200 + "x" + ")" * 200,
    "abs(x)",
    "x / 0",
    "log(-x)",
    "1e999",
    "x" * 2000,
]


def case_import(rng: random.Random, tmp: Path) -> list[str]:
    """``quadfl import`` of a truncated, tampered, huge or hostile flight log or column map."""
    import gzip as _gz

    kind = rng.choice(["ulog", "ulog", "csv", "csv", "map"])
    out = ["--out", str(tmp / "flight.npz")]
    if kind == "ulog":
        data = bytearray((FLIGHTS / "synthetic.ulg").read_bytes())
        how = rng.choice(["truncate", "flip", "size", "garbage", "empty", "magic"])
        if how == "truncate":
            data = data[: rng.randrange(len(data))]
        elif how == "flip":
            for _ in range(rng.choice([1, 4, 64])):
                data[rng.randrange(len(data))] = rng.randrange(256)
        elif how == "size":  # a message header claiming 65535 bytes
            off = rng.randrange(16, len(data) - 3)
            data[off : off + 2] = b"\xff\xff"
        elif how == "garbage":
            data += bytes(rng.randrange(256) for _ in range(rng.choice([1, 3, 1000])))
        elif how == "empty":
            data = bytearray()
        else:
            data = bytearray(b"ULog\x01\x12\x35\x01" + bytes(rng.randrange(256) for _ in range(rng.choice([8, 500]))))
        path = tmp / "f.ulg"
        path.write_bytes(bytes(data))
        return (
            ["import", str(path)]
            + out
            + (["--time-base", rng.choice(["vehicle_attitude", "nope"])] if rng.random() < 0.2 else [])
        )
    if kind == "csv":
        text = _gz.decompress((FLIGHTS / "synthetic_neural_fly.csv.gz").read_bytes()).decode()
        rows = text.splitlines()
        how = rng.choice(["cell", "cell", "row", "header", "truncate_gz", "binary", "time"])
        if how == "cell":
            i = rng.randrange(1, len(rows))
            cells = rows[i].split('"')
            j = rng.randrange(1, len(cells), 2) if len(cells) > 1 else 0
            cells[j] = rng.choice(HOSTILE_CELLS)
            rows[i] = '"'.join(cells)
        elif how == "row":
            rows.insert(rng.randrange(1, len(rows)), rng.choice(["", ",,,", "1,2", "x" * 100000]))
        elif how == "header":
            rows[0] = rng.choice(["", "t", rows[0].replace(",q,", ",q,q,"), rows[0].replace(",t,", ",T,")])
        elif how == "time":
            i = rng.randrange(2, len(rows))
            rows[i] = (
                rows[i].split(",", 2)[0]
                + ","
                + rng.choice(["0.0", "-1", "nan", "1e300"])
                + ","
                + rows[i].split(",", 2)[2]
            )
        body = "\n".join(rows).encode()
        if how == "binary":
            body = bytes(rng.randrange(256) for _ in range(2000))
        packed = _gz.compress(body)
        if how == "truncate_gz":
            packed = packed[: rng.randrange(len(packed))]
        path = tmp / "f.csv.gz"
        path.write_bytes(packed if rng.random() < 0.8 or how == "truncate_gz" else body)
        return ["import", str(path)] + out + (["--format", "csv"] if rng.random() < 0.5 else [])
    base = (ROOT / "src" / "quadfl" / "flight" / "maps" / "neural-fly.toml").read_text()
    how = rng.choice(["expr", "key", "type", "frame", "column", "toml"])
    if how == "expr":
        text = base.replace('t = "t"', f't = {{column = "t", value = {json.dumps(rng.choice(HOSTILE_EXPRESSIONS))}}}')
    elif how == "key":
        text = base + rng.choice(["\nbogus = 1\n", "\n[columns.extra]\ncolumn = 1\n", "\n[frames.x]\n"])
    elif how == "type":
        text = base.replace('quaternion_order = "xyzw"', rng.choice(["quaternion_order = 3", "quaternion_order = []"]))
    elif how == "frame":
        text = base.replace('world = "z-up"', rng.choice(['world = "ned"', 'world = "enu"', "world = 1"]))
    elif how == "column":
        text = base.replace(
            'position = "p"',
            rng.choice(
                [
                    'position = "nope"',
                    'position = ""',
                    f'position = "{"p" * 5000}"',
                    "position = {column = 1}",
                    'position = {column = "p", x = 1}',
                ]
            ),
        )
    else:
        text = rng.choice(["[[[[", "a = " + "[" * 10000, "\x00\x01", base[: rng.randrange(len(base))]])
    path = tmp / "map.toml"
    path.write_text(text)
    return ["import", str(FLIGHTS / "synthetic_neural_fly.csv.gz"), "--map", str(path)] + out


family("import")(case_import)


# ---- running one case -----------------------------------------------------------------------------
def _child(argv: list[str], out: Path, mem_bytes: int) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
    fd_out = os.open(out / "stdout", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    fd_err = os.open(out / "stderr", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd_out, 1)
    os.dup2(fd_err, 2)
    sys.stdout = io.TextIOWrapper(os.fdopen(1, "wb", 0), write_through=True)
    sys.stderr = io.TextIOWrapper(os.fdopen(2, "wb", 0), write_through=True)
    os.chdir(out)
    code = 99
    try:
        from quadfl.cli import main

        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    except MemoryError:
        code = 98
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 99
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code if isinstance(code, int) else 99)


def _shown(arg: str) -> str:
    return arg if len(arg) <= 200 else arg[:200] + "..."


def _walk_numbers(obj, path: str = ""):
    """(path, value) of every number in a parsed JSON document."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk_numbers(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk_numbers(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        yield path, obj


def nonfinite_result(argv: list[str], tmp: Path) -> str:
    """'' or why a completed command's result holds a non-finite value where none may be: a run's
    log, a PASS with a non-finite robustness (in ``quadfl run``'s requirement lines or a verdict), a
    verdict's worst parameters. (A FAIL with robustness nan, "undefined", or -inf for a diverged
    simulation is documented behaviour, not a finding.)"""
    out = (tmp / "stdout").read_text(errors="replace") if (tmp / "stdout").exists() else ""
    for ln in out.splitlines():
        words = ln.lower().replace("(", " ").replace(")", " ").split()
        if ("requirement" in words[:1] or ln.startswith("PASS")) and "pass" in words:
            if any(w.strip("+-,") in ("nan", "inf") for w in words):
                return f"PASS with a non-finite value: {ln.strip()[:160]}"
    verdict = None
    if argv[0] == "verify" and "--out" in argv:
        verdict = Path(argv[argv.index("--out") + 1]) / "verdict.json"
    if verdict is not None and verdict.is_file():
        try:
            doc = json.loads(verdict.read_text())
        except ValueError as exc:
            return f"verdict.json unreadable: {exc}"
        for i, f in enumerate(doc.get("findings", []) if isinstance(doc, dict) else []):
            rob = f.get("robustness")
            if f.get("verdict") == "PASS" and not (isinstance(rob, float | int) and math.isfinite(rob)):
                return f"verdict.json findings[{i}]: PASS with robustness {rob!r}"
            for path, v in _walk_numbers(f.get("worst_parameters") or {}, f"findings[{i}].worst_parameters"):
                if not math.isfinite(v):
                    return f"verdict.json {path} = {v!r}"
        if (
            isinstance(doc, dict)
            and doc.get("passed") is True
            and any(f.get("verdict") != "PASS" for f in doc.get("findings", []))
        ):
            return "verdict.json passed = true with a finding that is not PASS"
    return ""


def run_case(argv: list[str], tmp: Path, timeout: float, mem_bytes: int) -> tuple[str, str]:
    pid = os.fork()
    if pid == 0:
        _child(argv, tmp, mem_bytes)
    t0 = time.monotonic()
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "hang", f"over {timeout:g} s"
        time.sleep(0.01)
    err = (tmp / "stderr").read_text(errors="replace")
    if os.WIFSIGNALED(status):
        return "oom", f"killed by signal {os.WTERMSIG(status)}"
    code = os.WEXITSTATUS(status)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if code == 98 or "MemoryError" in err:
        return "oom", lines[-1] if lines else "MemoryError"
    if "Traceback" in err or code == 99:
        return "traceback", lines[-1] if lines else f"exit {code}"
    if code == 2:
        if len(lines) == 1 and lines[0].startswith("quadfl: error: "):
            return "error", lines[0]
        return "noisy", " | ".join(lines[:3])
    if code in (0, 1):
        why = nonfinite_result(argv, tmp)
        if why:
            return "nonfinite", why
    if code == 1:
        if (
            any(ln.startswith("quadfl: run failed:") for ln in lines)
            or any("FAIL" in ln for ln in lines)
            or (tmp / "stdout").read_text(errors="replace").strip()
        ):
            return "failed", next((ln for ln in lines if "failed" in ln), "exit 1")
        return "noisy", " | ".join(lines[:3]) or "exit 1 without a reason"
    if code == 0:
        log = tmp / "log.npz"
        if argv[0] == "run" and log.exists():
            import numpy as np

            with np.load(log, allow_pickle=False) as z:
                bad = [
                    k
                    for k in z.files
                    if k != "metadata"
                    and z[k].dtype.kind == "f"
                    and not np.isfinite(z[k]).all()
                    and k not in ("applied_forces",)
                ]
            if bad:
                return "nonfinite", f"non-finite {', '.join(bad)} in a completed run"
        if any("nan" in ln.lower().split() for ln in (tmp / "stdout").read_text().splitlines() if "FEASIBLE" in ln):
            return "nonfinite", "FEASIBLE with nan"
        return "ok", ""
    return "noisy", f"exit {code}: " + " | ".join(lines[:2])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=400, help="number of cases, spread over the families")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--family", action="append", choices=sorted(FAMILIES), help="only these families")
    ap.add_argument("--timeout", type=float, default=60.0, help="wall-clock limit per case [s]")
    ap.add_argument("--memory", type=float, default=6.0, help="address-space limit per case [GiB]")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every finding")
    ap.add_argument("--keep", metavar="DIR", help="write the cases into DIR and keep them (to reproduce a finding)")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Import everything a case needs before forking, so each child starts warm.
    import numpy  # noqa: F401

    import quadfl.cli  # noqa: F401
    import quadfl.scenario.format  # noqa: F401

    families = args.family or sorted(FAMILIES)
    rng = random.Random(args.seed)
    counts: dict[str, Counter] = defaultdict(Counter)
    findings: list[tuple[str, str, str, list[str]]] = []
    keep = Path(args.keep) if args.keep else None
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="quadfl-fuzz-") as root:
        root = keep or Path(root)
        base_log = root / "base.npz"
        from quadfl.cli import main as qmain

        rc = qmain(["run", "sim1", "--duration", "0.2", "--quiet", "--out", str(base_log)])
        assert rc == 0 and base_log.exists(), "the base log could not be made"
        ctx = Context(root=root, base_log=base_log)
        t0 = time.monotonic()
        for i in range(args.cases):
            name = families[i % len(families)]
            tmp = root / f"c{i}"
            tmp.mkdir(exist_ok=True)
            crng = random.Random(rng.getrandbits(64))
            argv = FAMILIES[name](crng, tmp, ctx)
            outcome, detail = run_case(argv, tmp, args.timeout, int(args.memory * 2**30))
            counts[name][outcome] += 1
            if outcome not in ("ok", "failed", "error"):
                findings.append((name, outcome, detail, argv))
                if args.verbose:
                    print(f"[{name}] {outcome}: {detail}\n    quadfl {' '.join(_shown(a) for a in argv)}", flush=True)
            elif args.verbose and outcome == "error":
                print(f"[{name}] {detail}", flush=True)
        wall = time.monotonic() - t0
    outcomes = ["ok", "failed", "error", "noisy", "traceback", "hang", "oom", "nonfinite"]
    print(f"\n{args.cases} cases, seed {args.seed}, {wall:.0f} s")
    print(f"{'family':<10}" + "".join(f"{o:>10}" for o in outcomes))
    for fam in families:
        print(f"{fam:<10}" + "".join(f"{counts[fam][o]:>10}" for o in outcomes))
    total = Counter()
    for c in counts.values():
        total.update(c)
    print(f"{'all':<10}" + "".join(f"{total[o]:>10}" for o in outcomes))
    if findings and not args.verbose:
        print("\nfindings:")
        for fam, outcome, detail, argv in findings[:40]:
            print(f"  [{fam}] {outcome}: {detail}\n      quadfl {' '.join(_shown(a) for a in argv)}")
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main())
