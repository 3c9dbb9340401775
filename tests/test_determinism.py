"""Determinism on real Drake: a seed fixes the estimates, whatever the worker count and run,
and fixes an assembly trial's outcome, event by event."""

from __future__ import annotations

from pathlib import Path

import pytest

import ccb
from ccb.basis import default_basis
from ccb.diagrams.assembly import run_trial
from ccb.diagrams.runner import estimate
from ccb.diagrams.scenario import Scenario
from ccb.errors import EstimatesError
from ccb.estimates import load_estimates

TIMING = {"seconds", "wall_s", "execution_s", "planning_s", "selection_s"}


def untimed(data):
    """`data` without its wall-time fields, at any depth."""
    if isinstance(data, dict):
        return {k: untimed(v) for k, v in data.items() if k not in TIMING}
    if isinstance(data, list | tuple):
        return [untimed(v) for v in data]
    return data


def table(fidelity: str, n: int, workers: int, seed: int = 0, steps: int = 300) -> dict:
    t = estimate(
        default_basis(), "insert", n=n, seed=seed, fidelity=fidelity, steps=steps,
        workers=workers, progress=False,
    )  # fmt: skip
    return untimed(t.summary_dict())


@pytest.mark.parametrize(("fidelity", "n", "steps"), [("kinematic", 12, 300), ("dynamic", 3, 80)])
def test_the_same_seed_gives_the_same_estimates_on_1_and_2_workers(fidelity, n, steps):
    one = table(fidelity, n, workers=1, steps=steps)
    two = table(fidelity, n, workers=2, steps=steps)
    again = table(fidelity, n, workers=2, steps=steps)
    assert one == two == again
    assert [e["n"] for e in one["estimates"]] == [n, n]
    # The comparison can fail: another seed draws other walkouts.
    other = table(fidelity, n, workers=2, seed=1, steps=steps)
    assert other["estimates"] != one["estimates"]


def shipped_estimates(action: str) -> dict:
    """The estimates the assembly selects with by default, else the shipped Table I file."""
    try:
        return load_estimates(default_basis(), [action])
    except EstimatesError:
        path = Path(ccb.__file__).parent / "data" / f"estimates_{action}.json"
        return load_estimates(default_basis(), [action], [path])


def test_the_same_seed_gives_the_same_assembly():
    estimates = shipped_estimates("insert")
    first = run_trial(Scenario(seed=0), estimates)
    second = run_trial(Scenario(seed=0), estimates)
    assert first["execution_s"] > 0 and first["events"]
    assert untimed(first) == untimed(second)
    for key in ("connects", "success", "failure", "events", "sim_s", "plan"):
        assert untimed(first[key]) == untimed(second[key]), key
    attempts = [a for c in first["connects"] for a in c["attempts"]]
    assert len(first["connects"]) == 2 and attempts  # both connects of the chair were tried
