"""The paper's claims hold at full length, and each scenario script runs and checks itself."""

from __future__ import annotations

import pytest

from conftest import run_script
from quadfl.studies.reproduce import reproduce


def test_every_paper_claim_holds():
    rep = reproduce(engine="mujoco", cross_check=None)
    failed = [c for c in rep.claims if not c.holds]
    assert not failed, failed
    assert len(rep.claims) == 9


@pytest.mark.parametrize("script", ["sim1.py", "sim2.py"])
def test_scenario_scripts(script):
    proc = run_script(script)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "PASS" in proc.stdout and "FAIL" not in proc.stdout


def test_scenario_script_bad_input():
    proc = run_script("sim1.py", "--dt", "0")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--dt" in proc.stderr
