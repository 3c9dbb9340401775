"""The estimators behind one interface, and `ccb estimate`, on real Drake walkouts."""

import json
import math
import subprocess
import sys

import pytest

from ccb.basis import default_basis
from ccb.cli import main
from ccb.diagrams.runner import estimate
from ccb.errors import CcbError, ControllerError, EstimatesError
from ccb.estimates import EstimateTable
from ccb.estimators import (
    check_request,
    checkpoint_header,
    open_checkpoint,
    pointwise_result,
    read_checkpoint,
)
from ccb.stats import Outcome

ESTIMATE_KEYS = {
    "label", "priority", "n", "p_hat", "ci95", "met", "met_ci95", "bad_progress", "partial",
    "mean_updates",
}  # fmt: skip
SUMMARY_KEYS = {
    "action", "method", "fidelity", "steps", "seed", "walkouts_per_composition", "seconds",
    "estimates",
}  # fmt: skip


def check_schema(summary: dict, n: int) -> None:
    assert SUMMARY_KEYS <= summary.keys()
    assert len(summary["estimates"]) == 2
    assert {e["label"] for e in summary["estimates"]} == {"pos ◁ rot", "rot ◁ pos"}
    for e in summary["estimates"]:
        assert ESTIMATE_KEYS <= e.keys()
        assert e["n"] == n and e["met"] + e["bad_progress"] + e["partial"] + e["failed"] == n
        assert 0 <= e["ci95"][0] <= e["p_hat"] <= e["ci95"][1] <= 1
        assert 0 <= e["met_ci95"][0] <= e["met"] / n <= e["met_ci95"][1] <= 1
        assert " ◁ ".join(reversed(e["priority"])) == e["label"]


# ---- pure helpers -----------------------------------------------------------------------


@pytest.mark.parametrize("p", [0.0, 0.37, 1.0])
def test_a_pointwise_prediction_scores_itself(p):
    r = pointwise_result("pos ◁ rot", 0, 7, p, 0.001)
    assert r.outcome is Outcome.PARTIAL and r.updates == 1 and r.score == pytest.approx(p)
    assert pointwise_result("pos ◁ rot", 0, 7, math.nan, 0.0).outcome is Outcome.FAILED


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n": 0}, "number of walkouts must be a positive"),
        ({"n": -2}, "number of walkouts must be a positive"),
        ({"n": True}, "number of walkouts must be a positive"),
        ({"steps": 0}, "steps must be a positive"),
        ({"workers": -1}, "workers must be a positive"),
        ({"seed": -1}, "seed must be a non-negative"),
        ({"method": "magic"}, "unknown method 'magic'"),
        ({"action": "pick-up"}, "unknown connect action 'pick-up'"),
    ],
)
def test_check_request_refuses_bad_input(kwargs, message):
    args = {"action": "insert", "method": "walkout", "n": 1, "steps": 1, "seed": 0, **kwargs}
    with pytest.raises(EstimatesError, match=message):
        check_request(default_basis(), args.pop("action"), **args)


def test_a_checkpoint_names_its_run(tmp_path):
    path = tmp_path / "c.jsonl"
    header = checkpoint_header(
        basis_hash="abc", method="walkout", seed=0, n=2, compositions=("a",), config={"x": (1,)}
    )
    with open_checkpoint(path, header, resume=True)[0]:  # a missing checkpoint is started
        assert read_checkpoint(path) == (header, [])
    other = {**header, "config": {"x": [2]}}
    with pytest.raises(EstimatesError, match=r"config.x is \[1\] there, \[2\] here"):
        open_checkpoint(path, other, resume=True)
    path.write_text(path.read_text() + '{"broken": \n{"more": 1}\n')
    with pytest.raises(EstimatesError, match="line 2 is corrupt"):
        read_checkpoint(path)


# ---- the estimators, on real walkouts ---------------------------------------------------


@pytest.mark.parametrize("bad", [{"n": 0}, {"fidelity": "ultra"}, {"action": "glue"}])
def test_estimate_refuses_bad_input(bad):
    args = {"action": "insert", "fidelity": "kinematic", "n": 1, **bad}
    with pytest.raises((EstimatesError, ControllerError)):
        estimate(None, args.pop("action"), **args, progress=False)


def test_walkout_estimates_of_insert_have_the_schema_and_provenance(tmp_path):
    table = estimate(
        None, "insert", fidelity="kinematic", n=20, steps=100, seed=4, workers=1,
        progress=False,
    )  # fmt: skip
    check_schema(table.summary_dict(), 20)
    assert (table.method, table.fidelity) == ("walkout", "kinematic")
    assert (table.steps, table.seed) == (100, 4)
    assert table.basis_hash == default_basis().hash and table.walkouts_per_composition == 20
    assert table.best().p_hat == max(e.p_hat for e in table.estimates)
    loaded = EstimateTable.load(table.save(tmp_path / "e.json"), default_basis(), "insert")
    assert loaded == table


def test_pointwise_estimates_of_insert_are_probabilities():
    table = estimate(None, "insert", method="pointwise", n=8, seed=2, workers=1, progress=False)
    check_schema(table.summary_dict(), 8)
    assert (table.fidelity, table.steps) == ("kinematic", 1)
    for e in table.estimates:
        assert 0 <= e.p_hat <= 1 and e.partial == 8 and e.mean_updates == 1


def test_online_walkouts_run_every_composition_from_one_state():
    table = estimate(
        None, "insert", method="online", fidelity="kinematic", steps=60, workers=1,
        progress=False,
    )  # fmt: skip
    check_schema(table.summary_dict(), 1)  # one state, deterministic walkouts: one each
    with pytest.raises(EstimatesError, match="one walkout per composition"):
        estimate(None, "insert", method="online", n=2, progress=False)
    with pytest.raises(EstimatesError, match="only for the online method"):
        estimate(None, "insert", start=([0.0] * 7, [0.0] * 7, [[1.0]]), progress=False)


def test_the_cli_estimates_end_to_end(tmp_path):
    out, summary = tmp_path / "est.json", tmp_path / "summary.json"
    run = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "estimate", "insert", "--walkouts", "6",
         "--fidelity", "kinematic", "--steps", "60", "--workers", "1", "--quiet",
         "--out", str(out), "--json", str(summary)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "P̂(s'|s,a)" in run.stdout and "pos ◁ rot" in run.stdout and run.stderr == ""
    data = json.loads(summary.read_text())
    check_schema(data, 6)
    assert (data["action"], data["method"], data["fidelity"]) == ("insert", "walkout", "kinematic")
    assert (data["steps"], data["seed"], data["walkouts_per_composition"]) == (60, 0, 6)
    table = EstimateTable.load(out, default_basis(), "insert")
    assert table.summary_dict()["estimates"] == data["estimates"]
    header, results = read_checkpoint(tmp_path / "est.json.ckpt.jsonl")
    assert header["n"] == 6 and len(results) == 12


def test_cli_resume_continues_the_checkpoint_beside_out(tmp_path, capsys):
    out = tmp_path / "est.json"
    args = ["estimate", "insert", "--walkouts", "3", "--fidelity", "kinematic", "--steps", "30",
            "--workers", "1", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    first = out.read_text()
    assert main([*args, "--resume"]) == 0  # everything is in the checkpoint: nothing reruns
    assert out.read_text() == first
    assert main([*args[:-2], "--seed", "1", "--out", str(out), "--resume"]) == 2
    assert "belongs to another run" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args",
    [
        ["--walkouts", "0"],
        ["--walkouts", "-3"],
        ["--steps", "0"],
        ["--steps", "-1"],
        ["--workers", "0"],
        ["--workers", "-2"],
        ["--seed", "-1"],
        ["--method", "magic"],
        ["--fidelity", "ultra"],
        ["--resume"],
        ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(args, capsys):
    assert main(["estimate", "insert", "--walkouts", "1", "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ccb: error: ") and err.count("\n") == 1


def test_cli_unknown_action_is_one_line_and_exit_2(capsys):
    assert main(["estimate", "glue", "--walkouts", "1"]) == 2
    err = capsys.readouterr().err
    assert "unknown connect action 'glue'" in err and err.count("\n") == 1
    assert issubclass(EstimatesError, CcbError)
