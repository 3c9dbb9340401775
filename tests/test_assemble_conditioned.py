"""`ccb assemble --method conditioned` as a user runs it: small dynamic training records
from `ccb estimate --starts ready --records`, trials of the swivel chair that select among
the compositions and the recovery chains at every connect attempt, a bumped trial whose
escape runs, and the refusals.

A chair trial is a real Drake simulation of about 20-30 s wall."""

import hashlib
import json

import numpy as np
import pytest
from clitools import ccb, refused

from ccb.basis import default_basis
from ccb.conditioned import Records
from ccb.diagrams.selection import default_training_path, entry_labels, fit_conditioned

WALKOUTS = "6"  # per entry: the records only need rows of every entry
LABELS = entry_labels(default_basis(), "insert")  # 2 compositions, 2 chains


@pytest.fixture(scope="module")
def train(tmp_path_factory):
    """Dynamic ready-start records of insert's compositions and of its recovery chains,
    kinematic ones of its compositions, and kinematic ones of screw."""
    d = tmp_path_factory.mktemp("train")
    runs = {
        "comps": ("insert",),
        "chains": ("insert", "--recovery"),
        "kinematic": ("insert", "--fidelity", "kinematic"),
        "screw": ("screw", "--fidelity", "kinematic", "--walkouts", "2"),
    }
    for name, args in runs.items():
        out = ccb(
            "--quiet", "estimate", *args[:1], "--starts", "ready", "--walkouts", WALKOUTS,
            "--seed", "3", "--workers", "1", *args[1:], "--records", str(d / f"{name}.npz"),
            "--out", str(d / f"{name}.json"),
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
    return {name: d / f"{name}.npz" for name in runs}


@pytest.fixture(scope="module")
def weak(train, tmp_path_factory):
    """The compositions' records with their scores cut to a tenth (none met): the chains
    rank first at any state, so the selection is an escape chain."""
    r = Records.load(train["comps"])
    path = tmp_path_factory.mktemp("weak") / "weak.npz"
    Records(r.labels, r.entry, r.q_start, r.q_goal, 0.1 * r.score, np.zeros_like(r.met),
            r.q_lo, r.q_hi, r.meta).save(path)  # fmt: skip
    return path


def assemble(json_path, *train, extra=()):
    args = [a for f in train for a in ("--train", str(f))]
    return ccb(
        "--quiet", "assemble", "swivel_chair", "--method", "conditioned", *args, "--trials",
        "1", "--json", str(json_path), *extra, timeout=600,
    )  # fmt: skip


def check_entries(trial) -> None:
    """Every attempt ran one entry of insert with its p̂, no entry twice in a connect."""
    assert trial["method"] == "conditioned"
    for c in trial["connects"]:
        attempts = c["attempts"]
        assert c["composition"] == attempts[0]["composition"] and c["p_hat"] == attempts[0]["p_hat"]
        assert 0.0 < c["selection_s"] < 1.0  # [s] a kNN at every attempt, no walkout
        labels = [a["composition"] for a in attempts]
        assert set(labels) <= set(LABELS) and len(set(labels)) == len(labels)
        for a in attempts:
            assert 0.0 <= a["p_hat"] <= 1.0
            assert (a["escape"] is not None) == a["composition"].startswith("escape → ")


@pytest.fixture(scope="module")
def plain(train, tmp_path_factory):
    """One conditioned trial, no bump: (its JSON path, the report)."""
    path = tmp_path_factory.mktemp("plain") / "chair.json"
    out = assemble(path, train["comps"], train["chains"])
    assert out.returncode == 0, out.stderr
    return path, json.loads(path.read_text())


def test_a_conditioned_trial_records_each_attempts_entry_and_its_p_hat(train, plain):
    path, report = plain
    (trial,) = report["trials"]
    check_entries(trial)
    assert trial["connects"], trial["events"][-5:]
    for c in trial["connects"]:  # selected at the ready pose the move reached
        assert c["attempts"][0]["start_error_m"] < 0.02
    data = train["comps"].read_bytes() + train["chains"].read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    header = json.loads(path.with_name(path.name + ".trials.jsonl").read_text().splitlines()[0])
    assert header["results"] == "ccb-assembly-trials/6" and header["method"] == "conditioned"
    assert header["train"] == {"insert": sha} and header["estimates"] is None
    learnt = report["train"]["insert"]
    assert learnt["sha256"] == sha and set(learnt["estimator"]["entries"]) == set(LABELS)
    assert learnt["rows"] == len(Records.load(train["comps"])) + len(Records.load(train["chains"]))


def test_a_bumped_trial_selects_from_the_bumped_arm_and_runs_the_escape(weak, train, tmp_path):
    out = assemble(tmp_path / "bumped.json", weak, train["chains"], extra=("--bump", "0.5"))
    assert out.returncode == 0, out.stderr
    (trial,) = json.loads((tmp_path / "bumped.json").read_text())["trials"]
    check_entries(trial)
    (column, *_) = trial["connects"]
    first = column["attempts"][0]
    assert first["composition"].startswith("escape → ")
    assert first["escape"]["ran"] and first["escape"]["updates"] >= 1
    # The selection read the arm the bump left (the bump lands after the compose step
    # starts): its site far off the ready pose, where an unbumped start is within 2 cm.
    assert first["start_error_m"] > 0.1
    texts = [text for _, text in trial["events"]]
    start = texts.index("(insert column base) compose")
    assert texts[start + 1] == "escape to the ready pose"
    assert trial["faults"][0]["kind"] == "bump"


def test_resuming_with_other_training_records_is_refused(plain, weak, train):
    path, _ = plain
    out = assemble(path, weak, train["chains"], extra=("--resume",))
    refused(out, "belongs to another run", "train.insert")


@pytest.mark.parametrize(
    ("method", "files", "words"),
    [
        ("estimates", ("comps",), ("--method conditioned only",)),
        ("conditioned", ("screw", "chains"), ("are of 'screw'", "uses insert")),
        ("conditioned", ("kinematic", "chains"), ("kinematic walkouts, not dynamic",)),
        ("conditioned", ("comps",), ("no walkouts of 'escape → rot ◁ pos'",)),
    ],
)
def test_bad_training_records_are_refused_in_one_sentence(train, tmp_path, method, files, words):
    args = [a for f in files for a in ("--train", str(train[f]))]
    out = ccb(
        "--quiet", "assemble", "swivel_chair", "--method", method, *args, "--json",
        str(tmp_path / "x.json"),
    )  # fmt: skip
    refused(out, *words)
    assert not (tmp_path / "x.json.trials.jsonl").exists()  # before any trial


def test_conditioned_selection_takes_no_estimates_and_names_missing_records(tmp_path):
    out = ccb("--quiet", "assemble", "swivel_chair", "--method", "conditioned", "--estimates",
              "table.json", "--json", str(tmp_path / "x.json"), cwd=tmp_path)  # fmt: skip
    refused(out, "takes no --estimates")
    assert not default_training_path("insert", "baxter/left").exists()  # none shipped
    out = ccb("--quiet", "assemble", "swivel_chair", "--method", "conditioned", "--arm", "left",
              "--json", str(tmp_path / "x.json"))  # fmt: skip
    refused(out, "records_insert_ready_baxter_left.npz", "--train")


def test_the_shipped_ready_records_pass_the_checks_of_execution():
    (trained,) = fit_conditioned(default_basis(), ["insert"]).values()
    assert trained.files == (str(default_training_path("insert")),)
    assert trained.labels == LABELS and set(trained.estimator.p_bar) == set(LABELS)
