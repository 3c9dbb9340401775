"""`ccb evaluate` as a user runs it: training records from `ccb estimate --records`, the
selectors on paired walkouts, determinism across worker counts, resume, and refusals.

Kinematic walkouts keep it to seconds; the dynamic figures are the README's."""

import json

import numpy as np
import pytest
from clitools import ccb, refused

from ccb.conditioned import ConditionedEstimator, Records
from ccb.estimators import checkpoint_path, read_checkpoint
from ccb.stats import Outcome

PAIRS = 8
TIMINGS = ("selection_us", "wall_s")


@pytest.fixture(scope="module")
def train(tmp_path_factory):
    """Kinematic training records of insert's compositions and of its recovery chains."""
    d = tmp_path_factory.mktemp("train")
    files = []
    for name, extra in (("comps", ()), ("chains", ("--recovery",))):
        out = ccb(
            "--quiet", "estimate", "insert", *extra, "--fidelity", "kinematic", "--walkouts",
            "30", "--seed", "4", "--workers", "1", "--records", str(d / f"{name}.npz"),
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        files.append(d / f"{name}.npz")
    return files


def _evaluate(train, json_path, *extra):
    args = [a for f in train for a in ("--train", str(f))]
    return ccb(
        "--quiet", "evaluate", "insert", "--fidelity", "kinematic", "--walkouts", str(PAIRS),
        "--seed", "9", *args, "--json", str(json_path), *extra,
    )  # fmt: skip


def _untimed(value):
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in TIMINGS}
    return value


def test_records_hold_each_walkouts_state_and_outcome(train):
    comps, chains = (Records.load(f) for f in train)
    assert comps.labels == ("rot ◁ pos", "pos ◁ rot") and len(comps) == 60
    assert chains.labels == ("escape → rot ◁ pos", "escape → pos ◁ rot")
    assert comps.meta["fidelity"] == "kinematic" and comps.meta["seed"] == 4
    assert comps.q_start.shape == (60, 7) and comps.met.dtype == bool
    assert np.all((comps.q_lo <= comps.q_start) & (comps.q_start <= comps.q_hi))


@pytest.fixture(scope="module")
def one(train, tmp_path_factory):
    """The report of one evaluation on one worker."""
    path = tmp_path_factory.mktemp("one") / "one.json"
    out = _evaluate(train, path, "--workers", "1")
    assert out.returncode == 0, out.stderr
    assert "conditioned" in out.stdout and "recovery" in out.stdout
    return path


def test_evaluate_is_the_same_on_any_worker_count_and_the_oracle_bounds_selection(
    train, one, tmp_path
):
    two = tmp_path / "two.json"
    assert _evaluate(train, two, "--workers", "2").returncode == 0
    a, b = (json.loads(p.read_text()) for p in (one, two))
    assert _untimed(a) == _untimed(b)

    # Pair by pair, from the checkpoint: the oracle meets wherever a selector does.
    header, results = read_checkpoint(checkpoint_path(one))
    met = {}
    for r in results:
        met.setdefault(r.composition_label, {})[r.index] = r.outcome is Outcome.MET
    comps = ("rot ◁ pos", "pos ◁ rot")
    oracle = [any(met[c][i] for c in comps) for i in range(PAIRS)]
    assert a["selectors"]["oracle"]["met"] == sum(oracle) / PAIRS
    best = a["selectors"]["global"]["composition"]
    assert all(oracle[i] >= met[best][i] for i in range(PAIRS))
    records = [Records.load(f) for f in train]
    estimator = ConditionedEstimator().fit(records[0])
    state = {r.index: r for r in results if r.composition_label == comps[0]}
    for i in range(PAIRS):
        pick, _ = estimator.select(state[i].q_start, state[i].q_goal, comps)
        assert oracle[i] >= met[pick][i]
    assert a["selectors"]["conditioned"]["met"] <= a["selectors"]["oracle"]["met"]
    assert 0 <= a["calibration"]["ece"] <= 1 and len(a["calibration"]["bins"]) == 10
    assert set(a["entries"]) == {*comps, "escape → rot ◁ pos", "escape → pos ◁ rot", "recovery"}


def test_a_resumed_evaluation_gives_the_same_report(train, one, tmp_path):
    whole, part = one, tmp_path / "part.json"
    assert _evaluate(train, part, "--workers", "1").returncode == 0
    ckpt = checkpoint_path(part)
    lines = ckpt.read_text().splitlines(keepends=True)
    ckpt.write_text("".join(lines[: len(lines) // 2]))  # as a killed run leaves it
    out = _evaluate(train, part, "--workers", "1", "--resume")
    assert out.returncode == 0, out.stderr
    a, b = (json.loads(p.read_text()) for p in (whole, part))
    assert _untimed(a) == _untimed(b)


def test_evaluate_refuses_bad_training_data(train, tmp_path):
    refused(_evaluate([tmp_path / "none.npz"], tmp_path / "r.json"), "do not exist")
    refused(_evaluate(train[:1], tmp_path / "r.json"), "no walkouts of 'escape → rot ◁ pos'")
    refused(_evaluate(train + train[:1], tmp_path / "r.json"), "the same entry")
    out = ccb(
        "--quiet", "evaluate", "insert", "--walkouts", "2", "--json", str(tmp_path / "r.json"),
        *(a for f in train for a in ("--train", str(f))),
    )  # fmt: skip
    refused(out, "kinematic walkouts, not dynamic")
    refused(ccb("estimate", "insert", "--recovery", "--method", "pointwise"), "by walkouts")
