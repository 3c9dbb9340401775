"""Every estimates table is checked against the action, basis and robot it is used for.

An insert table that held the screw compositions used to be accepted: the chair's assembly
then ran `pos ◁ screw ◁ rot` for insert, failed every connect, and reported "p̂ of the
chosen 0.996". And `--estimates` without a table for an action the task needs silently used
the shipped table for it.
"""

import json
import os
from pathlib import Path

import pytest
from clitools import ccb, refused

from ccb.basis import default_basis
from ccb.errors import EstimatesError
from ccb.estimates import EstimateTable, default_estimates_path, load_estimates


def shipped(action: str) -> dict:
    return json.loads(default_estimates_path(action, "uniform").read_text())


def test_an_insert_table_of_screw_compositions_is_refused_before_any_trial(tmp_path):
    path = tmp_path / "that.json"
    path.write_text(json.dumps({**shipped("screw"), "action": "insert"}))
    done = ccb("assemble", "swivel_chair", "--quiet", "--estimates", str(path), cwd=tmp_path)
    refused(done, "which is not a composition of 'insert'")
    assert list(tmp_path.iterdir()) == [path]  # no trial ran


def test_estimates_lacking_an_action_the_task_needs_are_refused(tmp_path):
    path = tmp_path / "insert.json"
    path.write_text(json.dumps(shipped("insert")))
    done = ccb("assemble", "table", "--quiet", "--estimates", str(path), cwd=tmp_path)
    refused(done, "have no table for 'screw', which the task needs")


def write(tmp_path, data) -> Path:
    path = tmp_path / "t.json"
    path.write_text(json.dumps(data))
    return path


def first(**changes):
    def edit(data):
        data["estimates"][0].update(changes)
        return data

    return edit


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: {**d, "estimates": d["estimates"][:1]}, "lacks 'pos ◁ rot' of 'insert'"),
        (lambda d: {**d, "estimates": d["estimates"] * 2}, "repeats composition"),
        (first(n=0, met=0, bad_progress=0, partial=0, failed=0), "inconsistent"),
        (lambda d: {**d, "method": "guesswork"}, "method 'guesswork' is unknown"),
        (lambda d: {**d, "fidelity": "vibes"}, "fidelity 'vibes' is unknown"),
        (lambda d: {**d, "robot": "panda/arm"}, "made on robot 'panda/arm', not 'baxter/right'"),
        (lambda d: {**d, "action": "glue"}, "not a connect action of the basis"),
        (lambda d: {**d, "basis_hash": "0" * 64}, "another basis"),
        (lambda d: {**d, "walkouts_per_composition": 0}, "is not its largest n, 500"),
        (lambda d: {**d, "seed": -1}, "'seed' >= 0"),
    ],
)
def test_every_load_checks_the_table_against_its_action_and_robot(tmp_path, make, message):
    path = write(tmp_path, make(shipped("insert")))
    with pytest.raises(EstimatesError, match=message):
        load_estimates(default_basis(), ["insert"], [path])


def test_a_table_names_its_robot_and_older_tables_are_baxters(tmp_path):
    data = shipped("insert")
    assert "robot" not in data  # the shipped tables predate the field
    table = EstimateTable.load(write(tmp_path, data), default_basis(), "insert", "baxter/right")
    assert table.robot == "baxter/right" and json.loads(table.to_json())["robot"] == "baxter/right"


def test_a_deeply_nested_table_is_one_sentence(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(EstimatesError, match="nested too deeply"):
        EstimateTable.load(path)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("insert",), "actions must be a list"),
        ((["insert"], "t.json"), "paths must be a list"),
        ((["insert"], [3]), "a list of names or paths"),
    ],
)
def test_load_estimates_refuses_a_string_for_a_list(args, message):
    with pytest.raises(EstimatesError, match=message):
        load_estimates(default_basis(), *args)
    with pytest.raises(EstimatesError, match="needs a CausalControlBasis"):
        load_estimates("basis", ["insert"])


def test_an_endless_or_waiting_estimates_file_is_refused(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for path in ("/dev/zero", fifo):
        with pytest.raises(EstimatesError, match="not a regular file"):
            EstimateTable.load(path)
    with pytest.raises(EstimatesError, match="an estimates file is a path, not 5"):
        EstimateTable.load(5)
    with pytest.raises(EstimatesError, match="must be a CausalControlBasis"):
        EstimateTable.load(fifo, basis="x")
