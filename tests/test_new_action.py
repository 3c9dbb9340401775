"""A connect action added to a basis YAML, and nothing else: it plans, estimates on two
workers and assembles, through the command line as a user runs it."""

import json

import pytest
import yaml
from clitools import ccb, refused
from pieces import one_legged

from ccb.basis import CausalControlBasis, default_basis
from ccb.pddl import domain_pddl

SHIPPED_BASIS = default_basis().to_yaml()


def basis_with_press(path):
    """The shipped basis plus `press`: pos and rot from the ready pose, then connect."""
    data = yaml.safe_load(SHIPPED_BASIS)
    data["causal_graphs"]["press"] = {
        "connect": True,
        "preconditions": [
            "holding(?obj)",
            "grounded(?target)",
            "can-press(?obj, ?target)",
            "at-pose(?obj, ready)",
        ],  # fmt: skip
        "controllers": ["pos", "rot"],
        "effects": ["connected(?obj, ?target)"],
    }
    data["temporal_graphs"]["press"] = {
        "params": ["obj", "target"],
        "steps": [{"move": "ready"}, "compose", "connect", "gripper_open"],
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return path


@pytest.fixture
def press(tmp_path):
    """(basis file, furniture directory) of a one-legged bench whose leg is pressed on."""
    return basis_with_press(tmp_path / "basis.yaml"), one_legged(tmp_path / "pieces", "bench",
                                                                  "press")  # fmt: skip


def test_the_generated_domain_has_the_new_action(press):
    basis = CausalControlBasis.from_yaml(press[0])
    assert "(:action press" in domain_pddl(basis)
    assert "(:action press" not in domain_pddl()


def test_a_new_action_plans_estimates_on_two_workers_and_assembles(press, tmp_path):
    basis, pieces = (str(p) for p in press)
    where = ["--basis", basis, "--furniture-path", pieces]
    planned = ccb("plan", "bench", *where)
    assert planned.returncode == 0, planned.stderr
    assert planned.stdout.startswith("(pick-up leg0)\n(press leg0 top)\n")

    table = tmp_path / "press.json"
    estimated = ccb(
        "estimate", "press", "--furniture", "bench", *where, "--workers", "2",
        "--walkouts", "2", "--fidelity", "kinematic", "--quiet", "--out", str(table),
    )  # fmt: skip
    assert estimated.returncode == 0, estimated.stderr
    data = json.loads(table.read_text())
    assert data["action"] == "press"
    assert data["basis_hash"] == CausalControlBasis.from_yaml(press[0]).hash
    assert sorted(e["label"] for e in data["estimates"]) == ["pos ◁ rot", "rot ◁ pos"]

    out = tmp_path / "a.json"
    assembled = ccb(
        "assemble", "bench", *where, "--estimates", str(table), "--quiet", "--json", str(out),
        timeout=600,
    )  # fmt: skip
    assert assembled.returncode == 0, assembled.stderr
    (trial,) = json.loads(out.read_text())["trials"]
    assert trial["plan"] == ["(pick-up leg0)", "(press leg0 top)"]
    assert trial["success"], trial["failure"]
    assert [c["action"] for c in trial["connects"]] == ["(press leg0 top)"]


def test_the_new_action_is_unknown_to_the_shipped_basis(press):
    refused(ccb("plan", "bench", "--furniture-path", str(press[1])), "press", "basis")
