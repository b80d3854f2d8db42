"""Monte Carlo sweeps (quadfl.studies.sweep, ``quadfl sweep``): sampling, tables, Dask, spec errors."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_one_line_error, run_cli, run_main
from quadfl import cli
from quadfl.sim.metrics import summarize
from quadfl.sim.run.simulate import simulate
from quadfl.studies.sweep import load_spec, parse_spec, run_case, run_sweep, sample, write_outputs

SPEC = """
scenario = "sim1"
n = 5
seed = 11
chunk = 2
duration = 0.2
band = 0.5
[realism]
rotor_limits = [-600.0, 600.0]
[realism.noise]
position = 0.005
attitude = 0.002
[vary]
"plant.mass" = { uniform = [1.6, 2.4] }
"plant.inertia_scale" = { normal = [1.0, 0.05] }
"initial.attitude.theta" = { list = [0.0, 0.0, 1.5707] }
"""


def _spec(tmp_path: Path, text: str = SPEC, name: str = "spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _same_table(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k in a:
        x, y = a[k], b[k]
        if x.dtype == object or x.dtype.kind in "US":
            assert list(x) == list(y), k
        else:
            np.testing.assert_array_equal(x, y, err_msg=k)


def test_sampling_is_seeded_and_follows_the_distributions(tmp_path):
    spec = load_spec(_spec(tmp_path, SPEC.replace("n = 5", "n = 400")))
    s1, s2 = sample(spec), sample(spec)
    for k in s1:
        np.testing.assert_array_equal(s1[k], s2[k])
    m = s1["plant.mass"]
    assert m.min() >= 1.6 and m.max() <= 2.4
    # 400 uniform draws: the mean's std is 0.8 / sqrt(12 * 400) = 0.0115; 4 sigma.
    assert abs(m.mean() - 2.0) < 4 * 0.8 / np.sqrt(12 * 400)
    assert set(s1["initial.attitude.theta"]) == {0.0, 1.5707}
    assert abs(np.std(s1["plant.inertia_scale"]) - 0.05) < 4 * 0.05 / np.sqrt(2 * 400)  # std of a sample std
    assert len(set(s1["realism.seed"])) > 390  # one noise seed per run
    other = sample(parse_spec({**spec.data, "seed": 12}, tmp_path))
    assert not np.array_equal(other["plant.mass"], m)


def test_sweep_rows_equal_single_runs_and_do_not_depend_on_chunking(tmp_path):
    spec = load_spec(_spec(tmp_path))
    res = run_sweep(spec, threads=1)
    rechunked = run_sweep(parse_spec({**spec.data, "chunk": 5}, tmp_path), threads=2)
    _same_table(res.columns, rechunked.columns)
    side_by_side = run_sweep(spec, threads=2)  # 3 chunks of a compiled controller at once, one lane each
    _same_table(res.columns, side_by_side.columns)
    c = res.columns
    # theta = 1.5707 draws are singular at t = 0 (|cos theta| < 1e-3); the rest complete.
    singular = c["initial.attitude.theta"] == 1.5707
    assert list(c["failure"][singular]) == ["singular"] * singular.sum()
    assert (c["status"][~singular] == "completed").all()
    # Attitude noise (std 0.002 rad) can move the first measurement out of the 1e-3 band; the
    # next ones fall into it as the vehicle, at 90 deg pitch, cannot hold its attitude.
    assert np.all(c["failure_time"][singular] < 0.05)
    # Every row is the single run of its sampled parameters (quadfl.sim.run.batch.case).
    for i in np.flatnonzero(~singular)[:2]:
        sc, plant = run_case(spec, i)
        assert plant.mass == c["plant.mass"][i] and sc.realism.seed == c["realism.seed"][i]
        m = summarize(simulate(sc, plant_params=plant))
        for key in ("final_position_error", "rms_position_error", "max_position_error", "peak_rotor_force", "max_tilt"):
            # running sums vs numpy's pairwise mean: a few ulp (see tests/test_batch.py)
            np.testing.assert_allclose(c[key][i], getattr(m, key), rtol=1e-12, err_msg=key)
    # Outputs: one CSV row per run, plots, and no NaN in the printed statistics despite the failures.
    paths = write_outputs(res, tmp_path / "out")
    names = {p.name for p in paths}
    assert {
        "runs.csv",
        "summary.txt",
        "envelope.png",
        "hist_final_error.png",
        "hist_peak_force.png",
        "failure_rate.png",
    } <= names
    with open(tmp_path / "out" / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == spec.n and rows[0]["plant.mass"] == repr(float(c["plant.mass"][0]))
    summary = (tmp_path / "out" / "summary.txt").read_text()
    assert "nan" not in summary.lower() and f"singular {singular.sum()}" in summary


def test_a_failing_chunk_stops_the_sweep_and_its_error_is_raised(tmp_path, monkeypatch):
    """Chunks run side by side: one that raises stops the others and its error reaches the caller."""
    import quadfl.studies.sweep as S

    real = S.run_chunk
    started = []

    def flaky(data, base_dir, start, overrides, nthread, progress=None):
        started.append(start)
        if start == 2:
            raise RuntimeError("chunk 2 broke")
        return real(data, base_dir, start, overrides, nthread, progress)

    monkeypatch.setattr(S, "run_chunk", flaky)
    spec = load_spec(_spec(tmp_path, SPEC.replace("n = 5", "n = 12")))
    with pytest.raises(RuntimeError, match="chunk 2 broke"):
        run_sweep(spec, threads=2)
    assert 2 in started


def test_dask_local_cluster_gives_the_same_table(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    spec = load_spec(_spec(tmp_path))
    local = run_sweep(spec, threads=1)
    with (
        distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0") as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = run_sweep(spec, client=client)
    _same_table(local.columns, remote.columns)
    np.testing.assert_array_equal(local.envelope, remote.envelope)


def test_cli_sweep_subprocess(tmp_path):
    spec = _spec(tmp_path, SPEC.replace("n = 5", "n = 2").replace("duration = 0.2", "duration = 0.05"))
    proc = run_cli("sweep", str(spec), "--out", str(tmp_path / "o"), "--threads", "1")
    assert proc.returncode == 0, proc.stderr
    assert "2 runs of paper-sim1" in proc.stdout and (tmp_path / "o" / "runs.csv").is_file()
    assert_one_line_error(  # a bad spec: in process (the end-to-end error line is test_cli's subprocess test)
        run_main(
            "sweep", str(_spec(tmp_path, SPEC.replace("n = 5", "n = 0"), "bad.toml")), "--out", str(tmp_path / "o")
        ),
        "n: expected an integer >= 1",
    )


@pytest.mark.parametrize(
    "change, needle",
    [
        (("n = 5\n", ""), "n: missing key"),
        (("seed = 11", "seed = 11\nsamples = 3"), "samples: unknown key"),
        (('"plant.mass"', '"plant.mas"'), "vary.plant.mas: unknown parameter; did you mean 'plant.mass'"),
        (("{ uniform = [1.6, 2.4] }", "{ beta = [1, 2] }"), "vary.plant.mass: expected one of"),
        (("{ uniform = [1.6, 2.4] }", "{ uniform = [2.4, 1.6] }"), "vary.plant.mass.uniform: need lo <= hi"),
        (
            ("{ uniform = [1.6, 2.4] }", "{ normal = [0.1, 1.0] }"),
            "vary.plant.mass: sample 1 (plant.mass = -1.74732) is refused",
        ),
        (("rotor_limits = [-600.0, 600.0]", "rotor_limits = [600.0, -600.0]"), "realism.rotor_limits"),
        (('scenario = "sim1"', 'scenario = "nope"'), "scenario: no such file or built-in scenario"),
        (("band = 0.5", "band = -1"), "band: must be positive"),
        (("n = 5", "n = [5"), "not valid TOML"),
        (('scenario = "sim1"', 'scenario = "sim1"\ncontroller = "nope"'), "controller: unknown controller 'nope'"),
        (('scenario = "sim1"', 'scenario = "sim1"\ncontroller = "missing.py:X"'), "controller: no such file"),
        (('scenario = "sim1"', 'scenario = "sim1"\ncontroller = 3'), "controller: expected a built-in name"),
    ],
)
def test_bad_specs_give_one_line_errors(tmp_path, capsys, change, needle):
    spec = _spec(tmp_path, SPEC.replace(*change))
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err


def test_bad_scheduler_and_missing_spec(tmp_path, capsys):
    assert cli.main(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "spec: no such file" in capsys.readouterr().err
    spec = _spec(tmp_path, SPEC.replace("duration = 0.2", "duration = 0.01"))
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--scheduler", "bogus://x:1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scheduler: cannot connect to 'bogus://x:1'" in err


CONTROLLER_SPEC = """
scenario = "sim1"
n = 3
seed = 4
chunk = 2
duration = 0.1
controller = "CONTROLLER"
[realism]
rotor_limits = [0.0, 40.0]
[realism.noise]
attitude = 0.002
[vary]
"plant.mass" = { uniform = [1.8, 2.2] }
"initial.position.x" = { normal = [0.0, 0.2] }
"""


@pytest.mark.parametrize(
    "controller, mode",
    [
        ("se3", "compiled"),
        ("ctl/example.py:ExamplePDBatched", "batched"),
        ("ctl/example.py:ExamplePD", "per-simulation"),
    ],
)
def test_a_sweep_runs_any_controller_and_records_it(tmp_path, capsys, controller, mode):
    """controller = NAME | FILE.py:CLASS (relative to the spec): every row is the single run of its
    case with that controller; the outputs name it and how it ran; the slower path says so."""
    import json
    import shutil

    from conftest import ROOT
    from quadfl.studies.sweep import controller_mode, make_sweep_controller

    (tmp_path / "ctl").mkdir()
    shutil.copy(ROOT / "scripts" / "example_controller.py", tmp_path / "ctl" / "example.py")
    path = _spec(tmp_path, CONTROLLER_SPEC.replace("CONTROLLER", controller))
    spec = load_spec(path)
    assert spec.controller == controller and controller_mode(spec) == mode
    res = run_sweep(spec, threads=1)
    c = res.columns
    assert (c["status"] == "completed").all()
    for i in range(spec.n):
        sc, plant = run_case(spec, i)
        single = simulate(
            sc, "mujoco", controller=make_sweep_controller(spec.controller_ref, spec.scenario), plant_params=plant
        )
        e = single.position_error[-1]
        assert c["final_position_error"][i] == np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        assert c["peak_rotor_force"][i] == np.abs(single.rotor_forces).max()
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--no-plots", "--threads", "1"]) == 0
    out, err = capsys.readouterr()
    assert f"  controller: {controller} ({mode})" in out
    assert ("slower than a batch" in err) == (mode == "per-simulation")
    meta = json.loads((tmp_path / "o" / "metadata.json").read_text())
    assert meta["controller"] == controller and meta["controller_mode"] == mode and meta["n"] == 3
