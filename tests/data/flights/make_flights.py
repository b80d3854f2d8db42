"""Writes the synthetic flights of tests/data/flights/ (a PX4 ULog and a Neural-Fly CSV) from one
analytic flight whose truth is known exactly, in PX4's and Neural-Fly's own conventions.

Run ``python tests/data/flights/make_flights.py`` to rewrite the shipped files (deterministic:
seeded noise, gzip without a timestamp). The tests import :func:`write_ulog` and :func:`write_csv`
to make deliberately mis-signed variants. The ULog is written by :func:`ulog_bytes`, a minimal
writer of the ULog file format (header, flag bits, formats, info, parameters, subscriptions, data),
since pyulog's writer needs a parsed log to start from.

The flight: p(t) = (0.8 sin 1.2t, 0.5 sin(0.9t + 0.3), 1 + 0.4 sin 2t) [m] (world z up), the thrust
axis along the specific force a + g e3, yaw psi(t) = 0.4 sin 0.5t, so position, attitude, rates and
specific force are one consistent rigid-body motion.
"""

from __future__ import annotations

import gzip
import io
import json
import struct
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

HERE = Path(__file__).parent
G = 9.81
DURATION = 4.0
F = np.diag([1.0, -1.0, -1.0])  # Rx(pi): z-up/FLU <-> NED/FRD (quadfl's convention for PX4 logs)


def truth(t: np.ndarray) -> dict[str, np.ndarray]:
    """Exact state at times t (world z up, body FLU): position, velocity, acceleration, quaternion
    (w, x, y, z), body rate (from the rotation's central difference, h = 1e-5 s: error ~1e-10 rad/s),
    specific force in the body frame."""

    def pva(t):
        p = np.stack([0.8 * np.sin(1.2 * t), 0.5 * np.sin(0.9 * t + 0.3), 1 + 0.4 * np.sin(2.0 * t)], -1)
        v = np.stack([0.96 * np.cos(1.2 * t), 0.45 * np.cos(0.9 * t + 0.3), 0.8 * np.cos(2.0 * t)], -1)
        a = np.stack([-1.152 * np.sin(1.2 * t), -0.405 * np.sin(0.9 * t + 0.3), -1.6 * np.sin(2.0 * t)], -1)
        return p, v, a

    def rot(t):
        _, _, a = pva(t)
        f = a + [0.0, 0.0, G]
        b3 = f / np.linalg.norm(f, axis=-1, keepdims=True)
        psi = 0.4 * np.sin(0.5 * t)
        b1d = np.stack([np.cos(psi), np.sin(psi), 0 * psi], -1)
        b2 = np.cross(b3, b1d)
        b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
        b1 = np.cross(b2, b3)
        return np.stack([b1, b2, b3], -1)  # columns: body axes in the world

    p, v, a = pva(t)
    r = rot(t)
    h = 1e-5
    rdot = (rot(t + h) - rot(t - h)) / (2 * h)
    wx = np.einsum("nji,njk->nik", r, rdot)  # R^T R' = [omega_B]x
    omega = np.stack([wx[:, 2, 1], wx[:, 0, 2], wx[:, 1, 0]], -1)
    f_b = np.einsum("nji,nj->ni", r, a + [0.0, 0.0, G])
    q = Rotation.from_matrix(r).as_quat(scalar_first=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return {
        "position": p,
        "velocity": v,
        "acceleration": a,
        "R": r,
        "quaternion": q,
        "body_rate": omega,
        "specific_force": f_b,
    }


# ----------------------------------------------------------------------------------------------------
# a minimal ULog writer (the ULog file format, version 1)
# ----------------------------------------------------------------------------------------------------
_TYPES = {"uint64_t": "Q", "float": "f", "int32_t": "i", "bool": "?", "uint8_t": "B"}


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def _fields(spec: str) -> list[tuple[str, str, int]]:
    out = []
    for item in spec.split(";"):
        if not item:
            continue
        typ, name = item.split(" ")
        n = 1
        if "[" in typ:
            typ, n_s = typ[:-1].split("[")
            n = int(n_s)
        out.append((typ, name, n))
    return out


def ulog_bytes(
    topics: dict[str, tuple[str, dict[str, np.ndarray]]], params: dict[str, float | int], info: dict[str, str]
) -> bytes:
    """A ULog of ``topics``: name -> (field spec "uint64_t timestamp;float[3] xyz;...", columns by field
    name (arrays (n,) or (n, k)), timestamps in us), the parameters and info strings."""
    buf = io.BytesIO()
    buf.write(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    buf.write(_msg(b"B", bytes(8) + bytes(8) + bytes(24)))
    for name, (spec, _) in topics.items():
        buf.write(_msg(b"F", f"{name}:{spec}".encode()))
    for k, v in info.items():
        key = f"char[{len(v)}] {k}".encode()
        buf.write(_msg(b"I", bytes([len(key)]) + key + v.encode()))
    for k, v in params.items():
        if isinstance(v, int):
            key = f"int32_t {k}".encode()
            buf.write(_msg(b"P", bytes([len(key)]) + key + struct.pack("<i", v)))
        else:
            key = f"float {k}".encode()
            buf.write(_msg(b"P", bytes([len(key)]) + key + struct.pack("<f", v)))
    records = []
    for msg_id, (name, (spec, cols)) in enumerate(topics.items()):
        buf.write(_msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode()))
        fields = _fields(spec)
        fmt = "<" + "".join(_TYPES[typ] * n for typ, _, n in fields)
        n_rows = len(cols["timestamp"])
        for i in range(n_rows):
            vals: list = []
            for typ, fname, n in fields:
                c = cols[fname]
                row = c[i]
                if n == 1:
                    vals.append(
                        int(row)
                        if typ in ("uint64_t", "int32_t", "uint8_t")
                        else (bool(row) if typ == "bool" else float(row))
                    )
                else:
                    vals.extend(float(x) for x in row)
            records.append((int(cols["timestamp"][i]), msg_id, struct.pack(fmt, *vals)))
    records.sort(key=lambda r: (r[0], r[1]))
    for _, msg_id, data in records:
        buf.write(_msg(b"D", struct.pack("<H", msg_id) + data))
    return buf.getvalue()


def write_ulog(path: Path, flip: str | None = None, seed: int = 1) -> Path:
    """The synthetic flight as a PX4 ULog (NED / FRD), with small seeded noise. ``flip``: a deliberate
    mistake for the tests: ``"vz"`` writes the vertical velocity z up (not NED), ``"accel"`` writes the
    accelerometer in FLU (not FRD), ``"rates"`` negates the body rates."""
    rng = np.random.default_rng(seed)
    t0 = 10.0  # s: a log starts after boot

    def stamps(rate):
        t = np.arange(0.0, DURATION, 1.0 / rate)
        return t, ((t0 + t) * 1e6).astype(np.int64)

    topics: dict[str, tuple[str, dict[str, np.ndarray]]] = {}
    t, us = stamps(50.0)
    s = truth(t)
    p = s["position"] @ F.T + rng.normal(0, 1e-3, (len(t), 3))
    v = s["velocity"] @ F.T + rng.normal(0, 5e-3, (len(t), 3))
    if flip == "vz":
        v[:, 2] = -v[:, 2]
    a = s["acceleration"] @ F.T
    ones = np.ones(len(t))
    topics["vehicle_local_position"] = (
        "uint64_t timestamp;uint64_t timestamp_sample;bool xy_valid;bool z_valid;bool v_xy_valid;bool v_z_valid;"
        "float x;float y;float z;float vx;float vy;float vz;float ax;float ay;float az;",
        {
            "timestamp": us,
            "timestamp_sample": us,
            "xy_valid": ones,
            "z_valid": ones,
            "v_xy_valid": ones,
            "v_z_valid": ones,
            "x": p[:, 0],
            "y": p[:, 1],
            "z": p[:, 2],
            "vx": v[:, 0],
            "vy": v[:, 1],
            "vz": v[:, 2],
            "ax": a[:, 0],
            "ay": a[:, 1],
            "az": a[:, 2],
        },
    )
    t, us = stamps(100.0)
    s = truth(t)
    rot = Rotation.from_matrix(F @ s["R"] @ F)  # FRD -> NED
    q = rot.as_quat(scalar_first=True)
    topics["vehicle_attitude"] = (
        "uint64_t timestamp;uint64_t timestamp_sample;float[4] q;",
        {"timestamp": us, "timestamp_sample": us, "q": q},
    )
    f = s["specific_force"] @ F.T + rng.normal(0, 0.05, (len(t), 3))
    if flip == "accel":
        f = f @ F.T
    topics["vehicle_acceleration"] = (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;",
        {"timestamp": us, "timestamp_sample": us, "xyz": f},
    )
    t, us = stamps(125.0)
    s = truth(t)
    w = s["body_rate"] @ F.T + rng.normal(0, 2e-3, (len(t), 3))
    if flip == "rates":
        w = -w
    topics["vehicle_angular_velocity"] = (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;",
        {"timestamp": us, "timestamp_sample": us, "xyz": w},
    )
    thrust = np.linalg.norm(s["specific_force"], axis=1) / (2 * G)  # normalised: hover at 0.5
    ctl = np.full((len(t), 12), np.nan)
    ctl[:, :4] = np.sqrt(thrust)[:, None]
    topics["actuator_motors"] = (
        "uint64_t timestamp;uint64_t timestamp_sample;float[12] control;",
        {"timestamp": us, "timestamp_sample": us, "control": ctl},
    )
    topics["vehicle_thrust_setpoint"] = (
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;",
        {"timestamp": us, "timestamp_sample": us, "xyz": np.stack([0 * thrust, 0 * thrust, -thrust], -1)},
    )
    params = {"CA_ROTOR_COUNT": 4, "MPC_THR_HOVER": 0.5, "CA_ROTOR0_PX": 0.15, "CA_ROTOR0_PY": 0.15}
    data = ulog_bytes(topics, params, {"sys_name": "quadfl synthetic", "ver_hw": "SYNTHETIC"})
    path.write_bytes(data)
    return path


def write_csv(path: Path, flip: str | None = None, seed: int = 2, rows: int | None = None) -> Path:
    """The synthetic flight in the Neural-Fly layout at 50 Hz, gzip (JSON-list cells, q scalar-last,
    ``w`` the world-frame angular velocity, ``fa`` a world-frame residual force). ``flip``: ``"w"``
    negates the rates, ``"vz"`` the vertical velocity."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION, 0.02)[:rows]
    s = truth(t)
    r = s["R"]
    w_world = np.einsum("nij,nj->ni", r, s["body_rate"]) + rng.normal(0, 2e-3, (len(t), 3))
    if flip == "w":
        w_world = -w_world
    v = s["velocity"] + rng.normal(0, 5e-3, (len(t), 3))
    if flip == "vz":
        v[:, 2] = -v[:, 2]
    p = s["position"] + rng.normal(0, 1e-3, (len(t), 3))
    q_xyzw = s["quaternion"][:, [1, 2, 3, 0]]
    thrust = np.linalg.norm(s["specific_force"], axis=1) / (2 * G)
    fa = np.stack([-0.5 + 0 * t, 0 * t, 0 * t], -1)
    out = io.StringIO()
    out.write(",t,p,p_d,v,v_d,q,R,w,T_sp,q_sp,hover_throttle,fa,pwm\n")
    for i in range(len(t)):
        cells = [
            str(i),
            repr(float(t[i])),
            json.dumps(p[i].tolist()),
            json.dumps(s["position"][i].tolist()),
            json.dumps(v[i].tolist()),
            json.dumps(s["velocity"][i].tolist()),
            json.dumps(q_xyzw[i].tolist()),
            json.dumps(r[i].tolist()),
            json.dumps(w_world[i].tolist()),
            json.dumps([float(thrust[i])]),
            json.dumps(q_xyzw[i].tolist()),
            json.dumps([0.5]),
            json.dumps(fa[i].tolist()),
            json.dumps([1000.0 + 1000 * thrust[i]] * 4),
        ]
        out.write(",".join(f'"{c}"' if c.startswith("[") else c for c in cells) + "\n")
    with open(path, "wb") as fh, gzip.GzipFile(fileobj=fh, mode="wb", mtime=0, filename="") as gz:
        gz.write(out.getvalue().encode())
    return path


if __name__ == "__main__":
    print(write_ulog(HERE / "synthetic.ulg"))
    print(write_csv(HERE / "synthetic_neural_fly.csv.gz"))
