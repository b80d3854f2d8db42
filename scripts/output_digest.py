"""SHA-256 digests of quadfl's outputs, to prove a refactoring changed no number.

Runs, through the command line as a user would, the logs of sim1, sim2-cg2 and suite-figure8 on
both engines, a batch (``quadfl sweep`` of a small spec, its ``runs.csv``), and ``quadfl compare``'s
CSV, and prints one digest per output. Log digests cover every array and the metadata without the
version string; CSVs are hashed without their wall-time columns (the only figures that are not
results).

    python scripts/output_digest.py            # the digests, one per line
    python scripts/output_digest.py --check F  # compare against a file of digests written before

Exit status 1 when ``--check`` finds a difference.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

SPEC = """scenario = "sim1"
n = 16
seed = 3
duration = 4.0
[vary]
"plant.mass" = { uniform = [1.8, 2.2] }
"initial.position.x" = { uniform = [-0.1, 0.1] }
[realism]
rotor_limits = [-600.0, 600.0]
[realism.noise]
position = 0.005
"""
VOLATILE_COLUMNS = {"wall_time", "wall_s", "wall"}


def _log_digest(path: Path) -> str:
    h = hashlib.sha256()
    with np.load(path, allow_pickle=False) as z:
        for name in sorted(z.files):
            if name == "metadata":
                md = json.loads(str(z[name]))
                md.pop("quadfl_version", None)
                md.pop("version", None)
                h.update(json.dumps(md, sort_keys=True).encode())
            else:
                a = np.ascontiguousarray(z[name])
                h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()[:16]


def _csv_digest(path: Path) -> str:
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    keep = [i for i, c in enumerate(rows[0]) if c not in VOLATILE_COLUMNS]
    h = hashlib.sha256()
    for row in rows:
        h.update(",".join(row[i] for i in keep if i < len(row)).encode() + b"\n")
    return h.hexdigest()[:16]


def digests() -> dict[str, str]:
    from quadfl.cli import main

    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        tmp = Path(tmp)
        for scenario in ("sim1", "sim2-cg2", "suite-figure8"):
            for engine in ("mujoco", "analytic"):
                path = tmp / f"{scenario}-{engine}.npz"
                assert main(["run", scenario, "--engine", engine, "--quiet", "--out", str(path)]) == 0
                out[f"log {scenario} {engine}"] = _log_digest(path)
        (tmp / "spec.toml").write_text(SPEC)
        assert main(["sweep", str(tmp / "spec.toml"), "--out", str(tmp / "sweep"), "--no-plots", "--quiet"]) in (0, 1)
        out["sweep runs.csv"] = _csv_digest(tmp / "sweep" / "runs.csv")
        assert (
            main(["compare", "--suite", "sim1", "suite-step", "--duration", "3", "--out", str(tmp / "cmp"), "--quiet"])
            == 0
        )
        out["compare comparison.csv"] = _csv_digest(tmp / "cmp" / "comparison.csv")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", metavar="FILE", help="digests written before (this script's output)")
    args = ap.parse_args()
    got = digests()
    lines = [f"{v}  {k}" for k, v in got.items()]
    print("\n".join(lines))
    if args.check:
        want = {
            ln.split("  ", 1)[1]: ln.split("  ", 1)[0] for ln in Path(args.check).read_text().splitlines() if "  " in ln
        }
        bad = [k for k in got if want.get(k) != got[k]]
        for k in bad:
            print(f"DIFFERS: {k}: {want.get(k)} -> {got[k]}", file=sys.stderr)
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
