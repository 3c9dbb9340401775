"""Walkouts with clutter (`WalkoutConfig.obstacles`): placement, contact counts, clearance.

Real walkout plants and Simulator runs (swivel chair insert, uniform starts, seed 0).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ccb.basis import default_basis
from ccb.clearance import ClearanceController
from ccb.controllers import controllers_from_basis
from ccb.diagrams import obstacles as clutter
from ccb.diagrams.runner import config_record
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError, EstimatesError
from ccb.estimates import EstimateTable, WalkoutResult, default_estimates_path
from ccb.settings import MAX_OBSTACLES

CHAIR = dict(furniture="swivel_chair", action="insert")
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("count", [-1, MAX_OBSTACLES + 1, True, 1.5, "2"])
def test_a_bad_obstacle_count_is_one_sentence(count):
    with pytest.raises(ControllerError, match="obstacles must be an integer in") as e:
        WalkoutConfig(**CHAIR, obstacles=count).validate()
    assert "\n" not in str(e.value)


def test_without_obstacles_nothing_records_them():
    # The checkpoints and results written before obstacles read the same.
    assert "obstacles" not in config_record(WalkoutConfig(**CHAIR))
    assert config_record(WalkoutConfig(**CHAIR, obstacles=2))["obstacles"] == 2
    result = WalkoutWorker(WalkoutConfig(**CHAIR, fidelity="kinematic")).run("rot ◁ pos")
    assert result.collisions is None and "collisions" not in result.to_dict()


@pytest.fixture(scope="module")
def cluttered():
    return WalkoutWorker(WalkoutConfig(**CHAIR, obstacles=2))


def _segment_distance(p, a, b) -> tuple[float, float]:
    """(distance [m] of p from the segment a-b, the fraction along it of its foot)."""
    u = float(np.dot(p - a, b - a) / np.dot(b - a, b - a))
    return float(np.linalg.norm(a + u * (b - a) - p)), u


def test_obstacles_lie_across_the_path_and_clear_of_its_ends(cluttered):
    plain = WalkoutWorker(WalkoutConfig(**CHAIR, fidelity="kinematic"))
    for index in range(4):
        result = cluttered.run("rot ◁ pos", index=index, seed=0)
        assert result.q_start == plain.run("rot ◁ pos", index=index, seed=0).q_start
        q_start, q_goal = np.array(result.q_start), np.array(result.q_goal)
        a, b = (cluttered.site_pose(q).translation() for q in (q_start, q_goal))
        assert len(cluttered.obstacle_poses) == 2
        for X in cluttered.obstacle_poses:
            off, u = _segment_distance(X.translation(), a, b)
            assert off <= clutter.OFFSET + 1e-9 and clutter.SPAN[0] <= u <= clutter.SPAN[1]
        assert not cluttered.touches_obstacle(q_start) and not cluttered.touches_obstacle(q_goal)


def test_a_cluttered_walkout_is_deterministic_and_counts_its_contacts(cluttered):
    first = [cluttered.run("rot ◁ pos", index=i, seed=0) for i in range(6)]
    again = [cluttered.run("rot ◁ pos", index=i, seed=0) for i in range(6)]
    for a, b in zip(first, again, strict=True):
        assert (a.outcome, a.updates, a.collisions, a.phi_end) == (
            b.outcome, b.updates, b.collisions, b.phi_end
        )  # fmt: skip
        assert isinstance(a.collisions, int) and 0 <= a.collisions <= a.updates
        assert WalkoutResult.from_dict(a.to_dict()) == a
    assert sum(r.collisions for r in first) > 0  # the straight path meets the boxes


def test_clearance_on_top_keeps_the_arm_off_the_obstacles():
    controllers = controllers_from_basis(default_basis(), ["pos", "rot"])
    controllers["clearance"] = ClearanceController(influence=0.05, safe=0.01)
    worker = WalkoutWorker(WalkoutConfig(**CHAIR, obstacles=2), controllers=controllers)
    runs = {
        label: [worker.run(label, index=i, seed=0).collisions for i in range(8)]
        for label in ("rot ◁ pos", "rot ◁ pos ◁ clearance")
    }
    without, with_clearance = sum(runs["rot ◁ pos"]), sum(runs["rot ◁ pos ◁ clearance"])
    assert with_clearance <= 0.2 * without, runs  # measured: 0.2 against 27.8 a walkout


def test_a_negative_collision_count_is_refused():
    record = WalkoutResult("rot ◁ pos", 0, 1, "met", 1.0, 0.5, 3, 0.1, collisions=2).to_dict()
    assert WalkoutResult.from_dict(record).collisions == 2
    with pytest.raises(EstimatesError, match="collisions must be >= 0"):
        WalkoutResult.from_dict({**record, "collisions": -1})
    with pytest.raises(EstimatesError, match="must be an integer"):
        WalkoutResult.from_dict({**record, "collisions": 1.5})


def test_ccb_estimate_with_obstacles_records_them_and_their_contacts(tmp_path):
    out = tmp_path / "insert.json"
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "--quiet", "estimate", "insert", "--obstacles", "2",
         "--walkouts", "3", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "2 obstacles" in done.stdout and "updates touching an obstacle" in done.stdout
    table = EstimateTable.load(out, default_basis(), "insert")
    assert table.obstacles == 2 and all(e.collisions >= 0 for e in table.estimates)
    data = json.loads(out.read_text())
    assert data["obstacles"] == 2 and all("collisions" in e for e in data["estimates"])
    shipped = json.loads(Path(default_estimates_path("insert")).read_text())
    assert "obstacles" not in shipped and "collisions" not in shipped["estimates"][0]


def test_a_bad_obstacle_flag_is_one_line(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "estimate", "insert", "--obstacles", "9",
         "--out", str(tmp_path / "x.json")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0 and "[0, 8]" in done.stderr


def test_pointwise_estimates_refuse_obstacles():
    from ccb.estimators import EstimateRequest

    request = EstimateRequest("insert", method="pointwise", obstacles=2)
    with pytest.raises(EstimatesError, match="the pointwise method has none"):
        request.validate(default_basis())


def test_a_walkout_leaves_no_obstacle_in_the_next_sample(cluttered):
    # An online estimate samples its start on a worker that ran walkouts before.
    before = cluttered.sample(np.random.default_rng(2))
    cluttered.run("rot ◁ pos", index=3, seed=0)
    assert cluttered.obstacle_poses  # placed, and left placed
    after = cluttered.sample(np.random.default_rng(2))
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


def test_pointwise_refuses_a_basis_with_clearance():
    from ccb.basis import CausalControlBasis
    from ccb.estimators import EstimateRequest

    basis = CausalControlBasis.from_yaml(EXAMPLES.joinpath("clearance_basis.yaml").read_text())
    with pytest.raises(EstimatesError, match="no signed distances"):
        EstimateRequest("insert", method="pointwise").validate(basis)


def test_cluttered_tables_and_records_are_refused_where_the_scene_has_none(tmp_path):
    from ccb.diagrams.evaluate import load_training
    from ccb.estimates import load_estimates

    out, records = tmp_path / "insert.json", tmp_path / "rec.npz"
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "--quiet", "estimate", "insert", "--obstacles", "1",
         "--walkouts", "2", "--fidelity", "kinematic", "--out", str(out), "--records",
         str(records)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    with pytest.raises(EstimatesError, match="made among 1 obstacles"):
        load_estimates(default_basis(), ["insert"], [out])
    with pytest.raises(EstimatesError, match="made among 1 obstacles"):
        load_training([records], "insert", "baxter/right", default_basis(), "kinematic", None)
