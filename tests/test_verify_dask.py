"""``quadfl verify`` on Dask: each batch's simulations as tasks on a local cluster give the same
campaign result as the in-process run, field for field (robustness, worst parameters and log,
witness, history, first violation, violation rate), and ``--scheduler`` with an address that does
not answer fails at once with sweep's one-line error.

The cluster is the one tests/test_sweep.py uses (two worker processes, one thread each), so every
task's arguments and results really cross a process boundary as plain data. Every comparison is
exact: a simulation depends only on its own inputs (its parameters and noise seed), never on the
batch it is in, the task, the worker or the thread count, so any difference is a bug (a slice sent
to the wrong task, results gathered out of order, a seed lost on the way), not round-off.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math

import numpy as np
import pytest

from quadfl import cli
from quadfl.errors import QuadflError, ScenarioError
from quadfl.studies import sweep
from quadfl.verify.campaign import load_campaign
from quadfl.verify.search import CampaignResult, run_campaign, run_verify_chunk

distributed = pytest.importorskip("dask.distributed")

# A hover 5 cm below its reference with sensor noise (each run's noise seed must reach its task),
# 2 s at 10 ms: a few milliseconds a simulation.
HOVER = """name = "hover-dask"
duration = 2.0
dt = 0.01
gains = "CG1"
[initial]
position = [0.0, 0.0, 0.95]
[reference]
x = "0"
y = "0"
z = "1"
yaw = "0"
[realism.noise]
position = 0.002
"""

CAMPAIGN = """name = "dask-test"
scenarios = ["hover.toml"]

[envelope]
"plant.mass" = { uniform = [1.6, 2.4] }
"initial.position.x" = { uniform = [-0.2, 0.2] }

[[requirement]]
name = "altitude"
formula = "always[1.5, end](abs(e_z) <= 20 cm)"

[[requirement]]
name = "tilt"
formula = "always[0, end](tilt <= 4 deg)"

[[requirement]]
name = "settle"
formula = "(e_p <= 0.5) until[0, 1.5] (e_p <= 0.05)"

[search]
SEARCH
"""

SEARCHES = {
    "nominal": 'method = "nominal"',
    "monte-carlo": 'method = "monte-carlo"\nbudget = 13\nseed = 5',
    "falsify": 'method = "falsify"\nbudget = 20\nseed = 2\npopulation = 6\nworst-case = true',
    "falsify-first": 'method = "falsify"\nbudget = 20\nseed = 4\npopulation = 6',
    "random": 'method = "random"\nbudget = 14\nseed = 1\npopulation = 5',
}


@pytest.fixture(scope="module")
def client():
    with (
        distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0") as cluster,
        distributed.Client(cluster) as c,
    ):
        yield c


def _campaign_file(tmp_path, search: str):
    (tmp_path / "hover.toml").write_text(HOVER)
    path = tmp_path / "campaign.toml"
    path.write_text(CAMPAIGN.replace("SEARCH", search))
    return path


def _same_result(local: CampaignResult, remote: CampaignResult) -> None:
    assert len(local.findings) == len(remote.findings) and not local.interrupted and not remote.interrupted
    for a, b in zip(local.findings, remote.findings):
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if f.name == "history":
                np.testing.assert_array_equal(x, y)
            elif f.name == "witness":
                assert _plain(x) == _plain(y), a.requirement
            elif f.name == "worst_log":
                assert x is not None and y is not None and set(x.arrays) == set(y.arrays)
                for k in x.arrays:
                    np.testing.assert_array_equal(x.arrays[k], y.arrays[k], err_msg=f"{a.requirement}: {k}")
                # The metadata too, but for where the log was recorded: the in-process log is row
                # ``simulation`` of its batch of ``nsim`` on ``nthread`` threads; the Dask run's is
                # rebuilt here as a batch of one.
                batch = {"nsim", "simulation", "nthread"}
                assert {k: v for k, v in x.metadata.items() if k not in batch} == {
                    k: v for k, v in y.metadata.items() if k not in batch
                }
                assert y.metadata["nsim"] == 1 and x.metadata["nsim"] >= 1
            else:
                assert x == y, (a.requirement, f.name, x, y)


def _plain(w) -> tuple:
    """A witness's fields, NaN written as a string (NaN != NaN)."""
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else str(v) for v in dataclasses.astuple(w))


@pytest.mark.parametrize("method", list(SEARCHES))
def test_dask_gives_the_in_process_result(tmp_path, client, method):
    campaign = load_campaign(_campaign_file(tmp_path, SEARCHES[method]))
    local = run_campaign(campaign, threads=2)
    # Tasks of at most 4 simulations: a generation of 6 is split in two, a chunk of 13 in four.
    seen = []
    remote = run_campaign(campaign, client=client, chunk=4, progress=lambda done, total: seen.append(done))
    _same_result(local, remote)
    spent = local.findings[0].simulations
    assert seen and seen[-1] == spent and seen == sorted(seen)  # progress per batch, as in-process
    # The run is not trivial: something is violated and something passes, so the worst parameters,
    # first violations and witnesses compared above are real ones.
    if method != "nominal":
        assert {f.passed for f in local.findings} == {True, False}
        assert any(f.first_violation is not None and f.worst_parameters for f in local.findings)
    if method == "monte-carlo":
        assert spent == 13 and all(f.probability is not None for f in local.findings)
    if method == "falsify":
        assert spent == 20 and all(len(f.history) == 20 for f in local.findings)


def test_default_tasks_share_a_batch_over_the_workers(tmp_path, client):
    campaign = load_campaign(_campaign_file(tmp_path, SEARCHES["monte-carlo"]))
    _same_result(run_campaign(campaign, threads=1), run_campaign(campaign, client=client))


def test_a_task_is_plain_data_in_and_out(tmp_path):
    """What a worker receives and returns: the campaign's parsed file, its folder, indices and arrays."""
    campaign = load_campaign(_campaign_file(tmp_path, SEARCHES["random"]))
    ov = {"plant.mass": np.array([1.7, 2.3]), "initial.position.x": np.array([0.1, -0.2])}
    part = run_verify_chunk(campaign.data, campaign.base_dir, campaign.source, 0, 0, ov, 1)
    assert set(part) == {"robustness", "status", "messages"}
    assert part["robustness"].shape == (3, 2) and list(part["status"]) == ["completed", "completed"]
    # The same two simulations in two tasks of one: each simulation's robustness depends on it alone.
    one = [
        run_verify_chunk(
            campaign.data, campaign.base_dir, campaign.source, 0, 0, {k: v[j : j + 1] for k, v in ov.items()}, 1
        )
        for j in range(2)
    ]
    np.testing.assert_array_equal(part["robustness"], np.concatenate([p["robustness"] for p in one], axis=1))


def test_an_unreachable_scheduler_fails_at_once_with_one_line(tmp_path, capsys, monkeypatch):
    path = _campaign_file(tmp_path, SEARCHES["random"])
    out = tmp_path / "o"
    assert cli.main(["verify", str(path), "--out", str(out), "--scheduler", "bogus://x:1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("quadfl: error: --scheduler: cannot connect to 'bogus://x:1'"), err
    assert not (out / "verdict.json").exists()  # nothing was judged: no verdict
    # A closed port: sweep's connect, its wait shortened (SCHEDULER_TIMEOUT_S is 3 s) to keep the test fast.
    monkeypatch.setattr(sweep, "connect", functools.partial(sweep.connect, timeout=0.5))
    calls = []
    with pytest.raises(ScenarioError, match=r"^--scheduler: cannot connect to 'tcp://127\.0\.0\.1:1' within 0\.5 s"):
        run_campaign(load_campaign(path), scheduler="tcp://127.0.0.1:1", progress=lambda *a: calls.append(a))
    assert calls == []  # refused before any simulation


def test_cli_scheduler_runs_on_the_cluster(tmp_path, client, capsys):
    path = _campaign_file(tmp_path, SEARCHES["falsify-first"])
    address = client.scheduler.address
    code_remote = cli.main(["verify", str(path), "--out", str(tmp_path / "r"), "--scheduler", address, "--quiet"])
    remote = capsys.readouterr().out
    code_local = cli.main(["verify", str(path), "--out", str(tmp_path / "l"), "--quiet"])
    local = capsys.readouterr().out
    assert code_remote == code_local == 1
    strip = lambda text: [ln for ln in text.splitlines() if "wrote" not in ln]  # noqa: E731
    assert strip(remote) == strip(local) and "FAIL" in remote
    verdicts = [json.loads((tmp_path / d / "verdict.json").read_text()) for d in "rl"]
    for v in verdicts:
        v.pop("wall_time_s")
    assert verdicts[0] == verdicts[1]


class _InlineClient:
    """A stand-in for ``dask.distributed.Client`` that runs each task at once, here; ``tamper``
    changes what a task returns (as a worker of another build would)."""

    def __init__(self, tamper=None):
        self.tamper = tamper
        self.tasks: list[int] = []

    def submit(self, fn, *args, pure=True):
        part = fn(*args)
        self.tasks.append(part["robustness"].shape[1])
        return _Done(self.tamper(part) if self.tamper else part)

    def gather(self, futures):
        return [f.value for f in futures]

    def cancel(self, futures):
        assert futures == []  # every task had finished

    def nthreads(self):
        return {"w0": 1, "w1": 2}


@dataclasses.dataclass
class _Done:
    value: dict

    def done(self) -> bool:
        return True


def test_tasks_split_each_batch_and_a_changed_robustness_is_refused(tmp_path):
    campaign = load_campaign(_campaign_file(tmp_path, SEARCHES["monte-carlo"]))
    inline = _InlineClient()
    _same_result(run_campaign(campaign, threads=1), run_campaign(campaign, client=inline))
    assert inline.tasks == [5, 5, 3]  # 13 simulations over the workers' 3 threads: ceil(13 / 3) a task

    def shifted(part):  # the worker's robustness off by one ulp
        return dict(part, robustness=np.nextafter(part["robustness"], np.inf))

    with pytest.raises(QuadflError, match=r"^requirement 'altitude': simulation \d+ gave robustness .* rerun here"):
        run_campaign(campaign, client=_InlineClient(shifted))
