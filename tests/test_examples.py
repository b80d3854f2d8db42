"""Every TOML the project ships as an example loads as what it is: a sweep spec, a scenario or a
policy's contract. An example that no longer loads is a broken first step for the user who copies it
(a sweep spec whose independent inertia draws broke I1 + I2 >= I3 once went unnoticed)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from quadfl.scenario.format import load_scenario
from quadfl.studies.sweep import load_spec

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted([*(ROOT / "examples").glob("*.toml"), *(ROOT / "docs" / "examples").glob("*.toml")])


def test_there_are_examples_to_check():
    assert len(EXAMPLES) >= 3, EXAMPLES


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_shipped_example_loads(path):
    data = tomllib.loads(path.read_text())
    if "vary" in data:  # a sweep spec: parsed, its draws checked (rigid-body inertia, limits, ranges)
        spec = load_spec(path)
        assert spec.n >= 1 and spec.vary
    elif "contract" in data:  # a learned policy's contract beside its weights
        from quadfl.control.contract import PolicyContract

        assert PolicyContract.read(path).observation == "quadfl-tracking"
    else:  # a scenario
        sc = load_scenario(path)
        assert sc.n_steps >= 1
