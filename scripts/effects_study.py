"""What each plant effect of the plant costs the paper's law, per preset, at the suite's speeds.

For each preset (crazyflie, iris, hummingbird) the paper's law (CG1) and the SE(3) baseline fly a
figure-8 scaled to the vehicle (the suite's 3 m x 1.5 m at 0.6 / 1.2 rad/s, or 1/4 of it for the
Crazyflie), once on the ideal plant (eq. 1 rotors) and once with each effect on:

* ``rotor``: rotor speeds as states (first-order motors, tau_m of the preset), thrust k_eta omega^2;
* ``aero``: RotorPy's aerodynamics on top (parasitic drag, rotor H-force, induced inflow, lift);
* ``aero+wind``: the same in a 3 m/s wind along x (the air velocity feeds every term);
* ``ground``: rotor model and the Cheeseman-Bennett ground effect, the course flown 2 rotor radii
  above the floor;
* ``latency``: a 20 ms transport delay on the ideal plant;
* ``ekf``: the error-state EKF on a 500 Hz IMU and a 100 Hz position/attitude fix (1 cm, 0.01 rad).

It prints the RMS and max position error [m] over the second half of each run (steady tracking;
the run starts on the course at its velocity) and, per effect, the cost relative to the
ideal plant for both controllers: where the paper's law loses more than SE(3), its model-based jerk
and snap feed-forward (p''' and p'''' computed from eqs. (3)-(4), which have no drag) turns against it.

    .venv/bin/python scripts/effects_study.py [--engine mujoco] [--dt 0.002] [--duration 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from quadfl.control import resolve_controller
from quadfl.model.vehicle import PRESET_ROTOR_RADIUS
from quadfl.scenario.format import parse_scenario
from quadfl.sim.run.simulate import simulate

PRESETS = ("crazyflie", "iris", "hummingbird")
EFFECTS = ("ideal", "rotor", "aero", "aero+wind", "ground", "latency", "ekf")


def scenario(preset: str, effect: str, dt: float, duration: float, engine: str):
    scale = 0.25 if preset == "crazyflie" else 1.0
    z0 = 2.0 * PRESET_ROTOR_RADIUS[preset] if effect == "ground" else 1.0
    vehicle: dict = {"preset": preset}
    realism: dict = {}
    if effect in ("rotor", "ground"):
        vehicle["rotor"] = {}
    if effect in ("aero", "aero+wind"):
        vehicle["aero"] = {}
    if effect == "aero+wind":
        realism["wind"] = {"velocity": [3.0, 0.0, 0.0]}
    if effect == "ground":
        realism["ground_effect"] = {}
    if effect == "latency":
        realism["latency"] = 0.02
    if effect == "ekf":
        realism.update(
            imu={"rate": 500.0, "gyro_noise": 0.005, "accel_noise": 0.05},
            fix={"rate": 100.0, "position_noise": 0.01, "attitude_noise": 0.01},
            estimator={"kind": "ekf"},
        )
    amp = 0.0 if effect == "ground" else 0.5 * scale
    return parse_scenario(
        {
            "name": f"{preset}-{effect}",
            "duration": duration,
            "dt": dt,
            "gains": "CG1",
            "engine": engine,
            # on the course at its own velocity p_r'(0): the error is tracking, not a start transient
            "initial": {"position": [0.0, 0.0, z0], "velocity": [1.8 * scale, 1.8 * scale, 0.6 * amp]},
            "reference": {
                "x": f"{3 * scale}*sin(0.6*t)",
                "y": f"{1.5 * scale}*sin(1.2*t)",
                "z": f"{z0} + {amp}*sin(0.6*t)",
                "yaw": "0",
            },
            "vehicle": vehicle,
            "realism": realism,
        }
    )


def errors(sc, controller: str) -> tuple[float, float, str]:
    ctrl = resolve_controller(controller, sc.vehicle.params, sc.gains)
    log = simulate(sc, controller=ctrl, max_position_error=50.0)
    e = np.linalg.norm(log.arrays["position"] - log.arrays["ref_position"], axis=1)
    e = e[len(e) // 2 :]  # the second half: steady tracking
    return float(np.sqrt(np.mean(e * e))), float(e.max()), log.metadata["status"]


def drag_offsets(speeds=(0.5, 1.0, 2.0), engine: str = "mujoco") -> None:
    """The hummingbird with aerodynamics on a straight line at speed V: the steady along-track
    offset against eq. (15)'s prediction e = (K3 / K1) d, with the drag acceleration at the hover
    speeds omega_h, d = (4 omega_h k_d V + c_Dx V^2) / m (tilt and lift neglected)."""
    import math

    from quadfl.control.gains import CG1
    from quadfl.model.rotor import HUMMINGBIRD_AERO, HUMMINGBIRD_ROTOR

    K = np.asarray(CG1.K, float)
    print("\n| V [m/s] | drag d [m/s^2] | (K3/K1) d [m] | paper [m] | SE(3) [m] | PID [m] |")
    print("|---|---|---|---|---|---|")
    for V in speeds:
        sc = parse_scenario(
            {
                "name": "line",
                "duration": 12.0,
                "dt": 0.005,
                "gains": "CG1",
                "engine": engine,
                "initial": {"position": [0.0, 0.0, 1.0], "velocity": [V, 0.0, 0.0]},
                "reference": {"x": f"{V}*t", "y": "0", "z": "1", "yaw": "0"},
                "vehicle": {"preset": "hummingbird", "aero": {}},
            }
        )
        p = sc.vehicle.params
        w_h = math.sqrt(p.mass * p.g / 4 / HUMMINGBIRD_ROTOR.k_eta)
        d = (4 * w_h * HUMMINGBIRD_AERO.k_d * V + HUMMINGBIRD_AERO.c_Dx * V * V) / p.mass
        row = []
        for name in ("paper", "se3", "pid"):
            log = simulate(sc, controller=resolve_controller(name, p, sc.gains))
            row.append(float(log.arrays["ref_position"][-1, 0] - log.arrays["position"][-1, 0]))
        print(f"| {V:g} | {d:.4f} | {K[2, 0] / K[0, 0] * d:.4f} | {row[0]:.4f} | {row[1]:.4f} | {row[2]:.4f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", default="mujoco", choices=("mujoco", "analytic"))
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--duration", type=float, default=16.0)
    ap.add_argument("--presets", nargs="*", default=list(PRESETS))
    ap.add_argument("--effects", nargs="*", default=list(EFFECTS))
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(
        "| preset | effect | paper RMS [m] | paper max [m] | SE(3) RMS [m] | SE(3) max [m] | paper / ideal | SE(3) / ideal |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for preset in args.presets:
        base: dict[str, float] = {}
        for effect in ["ideal", *[e for e in args.effects if e != "ideal"]]:
            sc = scenario(preset, effect, args.dt, args.duration, args.engine)
            row = {}
            for controller in ("paper", "se3"):
                rms, mx, status = errors(sc, controller)
                row[controller] = (rms, mx, status)
                if effect == "ideal":
                    base[controller] = rms
            (pr, pm, ps), (sr, sm, ss) = row["paper"], row["se3"]
            note = "" if ps == ss == "completed" else f" ({ps}, {ss})"
            print(
                f"| {preset} | {effect}{note} | {pr:.4g} | {pm:.4g} | {sr:.4g} | {sm:.4g} | "
                f"{pr / base['paper']:.3g} | {sr / base['se3']:.3g} |",
                flush=True,
            )
    print(f"({args.engine}, dt = {args.dt:g} s, {args.duration:g} s per run; {time.perf_counter() - t0:.0f} s)")
    drag_offsets(engine=args.engine)


if __name__ == "__main__":
    main()
