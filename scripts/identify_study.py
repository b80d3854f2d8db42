"""Identification numbers on the shared Neural-Fly flights: coefficients and standard errors, held-out
(leave one flight out) RMSE and R^2 of the residual force per axis, mean drag predicted against measured
per wind speed, the mass the authors' residual force implies, and the time ``identify`` takes.

    .venv/bin/python scripts/identify_study.py [--mass 2.645] [--vehicle iris] [--unknown-wind] [--baseline]

``--baseline`` also runs ``identify`` as it ran before its fits were sped up: scipy's MINPACK
Levenberg-Marquardt with the exact Jacobian from a cold start for every fit (``jacobian="analytic"``)
and BLAS with its default threads (``blas_threads=None``), in the same process, and prints the ratio of the two wall times and the
largest difference of any fitted number between them, in its standard errors (coefficients, winds)
or in absolute terms (scores).

The winds are those of the shared README (toward -x): nowind 0, 35wind 4.2, 70p20sint 8.5 + 2.4 sin t m/s;
``--unknown-wind`` fits them per flight instead. Needs ../shared/flightdata (exits 0 with a note without it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "flightdata" / "neural-fly"
WINDS = {"nowind": [0.0, 0.0, 0.0], "35wind": [-4.2, 0.0, 0.0], "70p20sint": ["-(8.5 + 2.4*sin(t))", "0", "0"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mass", type=float, default=2.645, help="kg (not in the files)")
    ap.add_argument("--vehicle", default="iris", help="base vehicle for geometry and k_eta")
    ap.add_argument("--unknown-wind", action="store_true")
    ap.add_argument("--baseline", action="store_true", help="also time the MINPACK reference fits")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"no {DATA}: nothing to measure")
        return 0
    # The modules the fits import on first use, imported here so that neither timed run pays for them.
    import scipy.optimize  # noqa: F401
    import scipy.signal  # noqa: F401

    import quadfl.model.rotor  # noqa: F401
    from quadfl.cli.identify import load_base_vehicle
    from quadfl.flight import read_flight
    from quadfl.flight.flightset import parse_wind
    from quadfl.flight.identify import (
        base_vehicle,
        flight_data,
        identify,
        predict_force_W,
        report_lines,
        residual_force_W,
    )

    vehicle = load_base_vehicle(args.vehicle)
    base = base_vehicle(vehicle, args.mass, "--mass")
    t0 = time.perf_counter()
    flights = []
    for path in sorted(DATA.glob("custom_figure8_*.csv.gz")):
        cond = path.name.split("_")[-1].split(".")[0]
        wind = None if args.unknown_wind else parse_wind(WINDS[cond], cond)
        flights.append(flight_data(read_flight(path), path.name[15:-7], base, wind))
    t_read = time.perf_counter() - t0
    res = identify(flights, base)
    print("\n".join(report_lines(res)))
    print(f"read {len(flights)} flights in {t_read:.2f} s; identify in {res.seconds:.2f} s")
    if args.baseline:
        ref = identify(flights, base, jacobian="analytic", blas_threads=None)
        print(
            f"identify as before (MINPACK from cold starts, default BLAS threads): {ref.seconds:.2f} s; now "
            f"{res.seconds:.2f} s (ratio {ref.seconds / res.seconds:.1f}x, the same process)"
        )
        _compare(res, ref)
    print("mean residual force x [N] per flight: measured (this thrust map) / authors' fa / predicted")
    for f in flights:
        meas = residual_force_W(res.force, f, base)
        pred, total = predict_force_W(res.force, f, base)
        pred_res = pred - f.R_WB[:, :, 2] * total[:, None]
        fa = f.source_residual_W
        print(
            f"  {f.name:22s} {meas[:, 0].mean():+.3f} / {fa[:, 0].mean() if fa is not None else float('nan'):+.3f}"
            f" / {pred_res[:, 0].mean():+.3f}"
        )
    # The mass the authors' fa implies: fa = m (p'' + g e3) - R e3 T, T linear in T_sp: least squares over m, k.
    rows, rhs = [], []
    for f in flights:
        if f.source_residual_W is None:
            continue
        log = read_flight(DATA / f"custom_figure8_{f.name}.csv.gz")
        if not log.has("thrust_setpoint"):
            continue
        a = f.acceleration_W + base.g * np.array([0.0, 0.0, 1.0])
        b3 = f.R_WB[:, :, 2] * np.asarray(log["thrust_setpoint"], float)[:, None]
        rows.append(np.stack([a.ravel(), -b3.ravel()], axis=1))
        rhs.append(f.source_residual_W.ravel())
    if rows:
        (m, k), *_ = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)
        print(f"the authors' fa fits m (p'' + g e3) - k T_sp R e3 with m = {m:.4g} kg, k = {k:.4g} N")
    return 0


def _compare(new, ref) -> None:
    """The largest difference between two identifications: coefficients and winds in the reference's
    standard errors, held-out RMSE [N] and R^2 absolute, the choices and drops compared."""
    a, b = new.force, ref.force
    print(
        f"  same model: {(a.thrust_model, a.aero_model) == (b.thrust_model, b.aero_model)}; "
        f"same drops: {sorted(a.dropped) == sorted(b.dropped)}; same motor verdict: "
        f"{new.motor.accepted == ref.motor.accepted}"
    )
    dz = [abs(a.coef[k] - b.coef[k]) / b.stderr[k] for k in b.coef if k in a.coef and b.stderr[k] > 0]
    dse = [abs(a.stderr[k] / b.stderr[k] - 1) for k in b.coef if k in a.stderr and b.stderr[k] > 0]
    dw = [abs(a.winds[f][i] - b.winds[f][i]) / b.wind_stderr[f][i] for f in b.winds for i in range(2)]
    rm = [abs(x - y) for s, t in zip(new.scores, ref.scores) for x, y in zip(s.rmse_W, t.rmse_W)]
    r2 = [abs(x - y) for s, t in zip(new.scores, ref.scores) for x, y in zip(s.r2_W, t.r2_W)]
    print(
        f"  max |coef difference| = {max(dz, default=0):.2g} standard errors; standard errors within "
        f"{max(dse, default=0):.2g} (relative); winds {max(dw, default=0):.2g} standard errors; held-out RMSE "
        f"{max(rm, default=0):.2g} N, R^2 {max(r2, default=0):.2g}; hover command "
        f"{abs(new.hover_command - ref.hover_command):.2g}"
    )


if __name__ == "__main__":
    sys.exit(main())
