"""The fidelity study (`ccb fidelity`): plant variants reach Drake, the comparison counts
right, the command runs and resumes, and estimates refuse any plant but the default."""

import json

import numpy as np
import pytest
from clitools import ccb, refused
from pydrake.geometry import Role
from pydrake.multibody.plant import DiscreteContactApproximation

from ccb.diagrams.fidelity import compare
from ccb.diagrams.runner import run_walkouts
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError, EstimatesError
from ccb.settings import WalkoutPlant


@pytest.mark.parametrize(
    "options, words",
    [
        ({"approximation": "tamsi"}, "unknown contact approximation"),
        ({"contact_model": "hydro"}, "unknown contact model"),
        ({"near_rigid_threshold": 0.0}, "near-rigid threshold"),
        ({"stiffness": -1.0}, "stiffness"),
        ({"friction": float("nan")}, "friction"),
    ],
)
def test_a_bad_plant_option_is_refused_in_one_sentence(options, words):
    with pytest.raises(ControllerError, match=words):
        WalkoutPlant(**options)


def test_the_plant_options_reach_drakes_plant_and_its_geometry():
    plant = WalkoutPlant(approximation="lagged", stiffness=1e5, friction=0.4)
    worker = WalkoutWorker(WalkoutConfig(plant=plant))
    d = worker._checker
    assert d.plant.get_discrete_contact_approximation() == DiscreteContactApproximation.kLagged
    inspector = d.scene_graph.model_inspector()
    ids = inspector.GetAllGeometryIds(Role.kProximity)
    assert ids
    for g in ids:
        props = inspector.GetProximityProperties(g)
        assert props.GetProperty("material", "point_contact_stiffness") == 1e5
        mu = props.GetProperty("material", "coulomb_friction")
        assert (mu.static_friction(), mu.dynamic_friction()) == (0.4, 0.4)
    inspector = WalkoutWorker(WalkoutConfig())._checker.scene_graph.model_inspector()
    for g in inspector.GetAllGeometryIds(Role.kProximity):  # the models' own
        assert not inspector.GetProximityProperties(g).HasProperty(
            "material", "point_contact_stiffness"
        )


def test_estimates_refuse_a_plant_other_than_the_default():
    config = WalkoutConfig(plant=WalkoutPlant(approximation="similar"))
    with pytest.raises(EstimatesError, match="default walkout plant"):
        run_walkouts(config, ["pos ◁ rot"], 1, 0, workers=1, progress=False)


def test_compare_counts_outcomes_and_the_largest_joint_difference():
    ref = (["met", "bad_progress", "met"], [np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((0, 2))])
    var = (["met", "met", "met"], [np.full((2, 2), 0.1), np.array([[0.0, 0.3]]), np.zeros((4, 2))])
    got = compare(ref, var)
    assert got["same_outcome"] == pytest.approx(2 / 3)
    assert got["differ"] == {"bad_progress → met": 1}
    assert got["path_error_rad"]["max"] == pytest.approx(0.3)
    assert got["path_error_rad"]["median"] == pytest.approx(0.1)
    assert (got["met"], got["met_reference"]) == (1.0, pytest.approx(2 / 3))


def test_the_study_runs_from_the_command_line_and_resumes_without_running_again(tmp_path):
    out = tmp_path / "study.json"
    args = ["fidelity", "--pairs", "2", "--action", "insert", "--starts", "ready",
            "--variant", "dt 0.025 s", "--json", str(out)]  # fmt: skip
    first = ccb(*args)
    assert first.returncode == 0, first.stderr
    report = json.loads(out.read_text())
    assert [v["name"] for v in report["variants"]] == ["default", "dt 0.025 s"]
    for row in report["variants"]:
        cell = row["insert"]["ready"]
        assert 0.0 <= cell["same_outcome"] <= 1.0 and cell["walkouts_per_s"] > 0
        assert cell["path_error_rad"]["max"] >= cell["path_error_rad"]["median"] >= 0.0
    assert report["variants"][0]["insert"]["ready"]["rate_vs_default"] == 1.0
    assert "reference" in first.stderr and "dt 0.025 s" in first.stderr

    again = ccb(*args, "--resume")
    assert again.returncode == 0, again.stderr
    assert "ready starts" not in again.stderr  # every cell came from the run log
    resumed = json.loads(out.read_text())
    for a, b in zip(report["variants"], resumed["variants"], strict=True):
        assert a["insert"]["ready"]["same_outcome"] == b["insert"]["ready"]["same_outcome"]
        assert a["insert"]["ready"]["path_error_rad"] == b["insert"]["ready"]["path_error_rad"]


def test_an_unknown_variant_is_refused(tmp_path):
    out = ccb("fidelity", "--variant", "rk3", "--json", str(tmp_path / "s.json"))
    refused(out, "rk3")
