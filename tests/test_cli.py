"""The command line as a user meets it: summaries, logs, CSV, one-line errors, partial logs."""

from __future__ import annotations

import json

import numpy as np

from conftest import assert_one_line_error, run_cli, run_main
from quadfl.cli import main
from quadfl.log import ATTITUDE_ARRAYS, LOG_ARRAYS, load_log

SCENARIO = """
name = "cli-test"
duration = 0.5
dt = 0.001
gains = "CG1"
[initial]
position = [0.0, -1.0, 0.0]
[reference]
x = "cos(t)"
y = "sin(t)"
z = "sqrt(t + 0.1)"
yaw = "sin(t + 0.1)/(t + 0.1)"
"""


def test_run_builtin_writes_npz_and_csv(tmp_path):
    out, csv = tmp_path / "sim1.npz", tmp_path / "sim1.csv"
    proc = run_main("run", "sim1", "--duration", "0.3", "--engine", "analytic", "--out", str(out), "--csv", str(csv))
    assert proc.returncode == 0, proc.stderr
    for needle in ("position error: final", "RMS", "yaw error: final", "peak |f|", "max tilt"):
        assert needle in proc.stdout
    with np.load(out, allow_pickle=False) as npz:
        # the core schema, the derived attitude arrays, no limit arrays (the paper's vehicle has none)
        assert set(npz.files) == set(LOG_ARRAYS) | set(ATTITUDE_ARRAYS) | {"metadata"}
        meta = json.loads(str(npz["metadata"]))
        assert npz["t"].shape == (301,) and npz["position"].shape == (301, 3) and npz["rotor_forces"].shape == (301, 4)
    assert meta["engine"] == "analytic" and meta["dt"] == 0.001 and meta["gains"]["name"] == "CG1"
    assert meta["quadfl_version"] and meta["scenario"] == "paper-sim1" and meta["status"] == "completed"
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("# {") and lines[1].startswith("t,position_x,position_y,position_z")
    assert len(lines) == 2 + 301


def test_run_toml_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    proc = run_main("run", str(path))
    assert proc.returncode == 0, proc.stderr
    assert "cli-test on mujoco" in proc.stdout


def _main_error(capsys, *args: str) -> str:
    """In-process ``quadfl ARGS`` (cheap); returns its one stderr line after checking exit 2."""
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, (code, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_bad_inputs_one_line_subprocess(tmp_path):
    """End to end: what a user sees in a shell."""
    assert_one_line_error(run_cli("run", str(tmp_path / "missing.toml")), "no such file", "missing.toml")
    assert_one_line_error(run_cli("run", "sim1", "--duration", "0.01", "--out", "/proc/forbidden/x.npz"), "--out")


def test_bad_inputs_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    cases = [
        (SCENARIO.replace("dt = 0.001", "dt = -0.001"), "dt: must be positive"),
        (SCENARIO.replace('gains = "CG1"', 'gains = "fast"'), "gains: unknown gains 'fast'"),
        (SCENARIO.replace("[initial]", "[initial]\nattitude = [0.0, 1.5707963267948966, 0.0]"), "singular"),
        (SCENARIO.replace("duration = 0.5", ""), "duration: missing key"),
        (
            SCENARIO.replace("position = [0.0, -1.0, 0.0]", "position = [0.0, nan, 0.0]"),
            "initial.position: values must be finite",
        ),
        ("not = [toml", "not valid TOML"),
    ]
    for text, needle in cases:
        bad.write_text(text)
        assert needle in _main_error(capsys, "run", str(bad))
    assert "--dt" in _main_error(capsys, "run", "sim1", "--dt", "-1")
    assert "--engine" in _main_error(capsys, "run", "sim1", "--engine", "ode")
    assert "--csv" in _main_error(capsys, "run", "sim1", "--csv", str(tmp_path))


def test_failed_run_writes_partial_log_and_exits_1(tmp_path):
    path = tmp_path / "fall.toml"
    # p_r'' = -g k: the law must drive u -> 0, where N is singular
    text = (
        SCENARIO.replace('x = "cos(t)"', 'x = "0"')
        .replace('y = "sin(t)"', 'y = "0"')
        .replace('z = "sqrt(t + 0.1)"', 'z = "-4.905*t**2"')
    )
    path.write_text(text.replace("duration = 0.5", "duration = 5.0").replace("[0.0, -1.0, 0.0]", "[0.0, 0.0, 0.0]"))
    out = tmp_path / "fall.npz"
    proc = run_main("run", str(path), "--out", str(out))
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "singular" in proc.stderr
    log = load_log(out)
    assert log.metadata["status"] == "singular" and 1 < log.n < 5001


def test_scenarios_listing():
    proc = run_main("scenarios")
    assert proc.returncode == 0 and "sim1" in proc.stdout and "sim2-cg2" in proc.stdout
    # Columns are as wide as their widest cell: every row's duration starts at the header's
    # "duration", also after the longest names (hummingbird-aero-circle, iris-ground-effect).
    lines = proc.stdout.splitlines()
    col = lines[0].index("duration")
    assert col >= max(len(line.split()[0]) for line in lines[1:]) + 2
    for line in lines[1:]:
        name = line.split()[0]
        assert line[len(name) : col].strip() == "" and line[col].isdigit(), line


def test_load_log_rejects_non_logs(tmp_path):
    import pytest

    from quadfl.errors import LogError

    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(LogError, match="not a quadfl log"):
        load_log(other)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(LogError, match="not a quadfl log"):
        load_log(text)


def test_every_subcommand_is_registered_with_its_options(capsys):
    """Each subcommand's module registers it on the one parser (quadfl.cli.build_parser)."""
    import pytest

    from quadfl import cli

    for name, option in (
        ("run", "--controller-option"),
        ("render", "--camera"),
        ("reproduce", "--no-cross-check"),
        ("compare", "--suite"),
        ("scenarios", "--help"),
        ("sweep", "--scheduler"),
        ("check", "--rotor-limits"),
    ):
        with pytest.raises(SystemExit) as exc:
            cli.build_parser().parse_args([name, "--help"])
        out = capsys.readouterr().out
        assert exc.value.code == 0 and out.startswith(f"usage: quadfl {name}") and option in out, (name, out)


def test_python_m_quadfl_is_the_command():
    import subprocess
    import sys

    from quadfl import __version__

    proc = subprocess.run([sys.executable, "-m", "quadfl", "--version"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == f"quadfl {__version__}", proc.stderr


def test_infeasibility_warning_is_brief_and_verbose_gives_the_numbers(capsys):
    """iris-step asks more of the rotors than their limits [0, 7.07] N from the first step: one short
    warning line (what and when, no forces), the full verdict with the forces under --verbose."""

    args = ["run", "iris-step", "--duration", "0.05", "--engine", "analytic", "--quiet"]
    assert main(args) == 0
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "infeasible" in ln]
    assert len(warn) == 1
    assert warn[0].startswith("quadfl: warning: iris-step: infeasible: the commands leave the rotor limits for t in [")
    assert "from the initial error" in warn[0] and warn[0].endswith("(--verbose gives the numbers)")
    assert " N on rotor " not in warn[0] and len(warn[0]) < 160
    assert main([*args, "--verbose"]) == 0
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "infeasible" in ln]
    assert len(warn) == 1 and " N on rotor 1 at t = " in warn[0] and "rotor limits [0, 7.0664] N" in warn[0]
