"""Walkouts from the supervisor's ready pose: the start distribution execution gives."""

import numpy as np
import pytest

from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError


@pytest.fixture(scope="module")
def insert_worker():
    return WalkoutWorker(WalkoutConfig(action="insert", fidelity="kinematic", starts="ready"))


@pytest.fixture(scope="module")
def screw_worker():
    config = WalkoutConfig(
        furniture="table", action="screw", fidelity="kinematic", starts="ready", ready_noise=0.0
    )
    return WalkoutWorker(config)


def test_a_noiseless_ready_start_is_the_goal_site_raised_along_its_axis():
    config = WalkoutConfig(action="insert", fidelity="kinematic", starts="ready", ready_noise=0.0)
    worker = WalkoutWorker(config)
    for seed in range(5):
        q_start, q_goal, _ = worker.sample(np.random.default_rng(seed))
        X_goal, X_start = worker.site_pose(q_goal), worker.site_pose(q_start)
        offset = X_goal.inverse().multiply(X_start)  # the start in the goal site's frame
        lo, hi = config.ready_distance
        assert lo - 2e-3 <= offset.translation()[2] <= hi + 2e-3
        assert np.linalg.norm(offset.translation()[:2]) < 2e-3  # along the axis only
        assert offset.rotation().ToAngleAxis().angle() < 0.02  # [rad] IK's tolerance


def test_ready_noise_turns_each_joint_within_its_bound(insert_worker):
    noise = insert_worker.config.ready_noise
    clean = WalkoutWorker(
        WalkoutConfig(action="insert", fidelity="kinematic", starts="ready", ready_noise=0.0)
    )
    compared = 0
    for seed in range(6):  # the same draws up to the noise, unless a retry diverged
        q_noisy, g_noisy, _ = insert_worker.sample(np.random.default_rng(seed))
        q_clean, g_clean, _ = clean.sample(np.random.default_rng(seed))
        if np.array_equal(g_noisy, g_clean):
            d = np.abs(q_noisy - q_clean)
            assert np.all(d <= noise + 1e-12) and np.any(d > 0.1 * noise), d
            compared += 1
    assert compared >= 3


def test_a_screw_starts_its_turn_away_from_its_goal(screw_worker):
    screw = screw_worker.controllers["screw"]
    kin = screw_worker.kinematics
    for seed in range(4):
        q_start, q_goal, _ = screw_worker.sample(np.random.default_rng(seed))
        j = screw.joint
        assert abs(abs(q_start[j] - q_goal[j]) - screw.theta) < 1e-6
        assert kin.q_lo[j] <= q_start[j] <= kin.q_hi[j]


def test_ready_walkouts_meet_their_objectives(insert_worker, screw_worker):
    results = [insert_worker.run("rot <| pos", i, seed=0) for i in range(8)]
    results += [screw_worker.run("rot <| screw <| pos", i, seed=0) for i in range(8)]
    assert all(r.error is None for r in results), [r.error for r in results]
    # From 6 cm above the goal, nearly every walkout converges: this is what execution sees.
    assert np.mean([r.score for r in results]) >= 0.85


def test_start_at_gives_an_online_walkout_from_the_current_state(insert_worker):
    q_start, q_goal, X_WT = insert_worker.sample(np.random.default_rng(7))
    X_WS = insert_worker.site_pose(q_goal)
    q, q_online, X_WT_online = insert_worker.start_at(q_start, X_WS)
    assert np.array_equal(q, q_start)
    assert np.allclose(X_WT_online.GetAsMatrix4(), X_WT.GetAsMatrix4(), atol=1e-9)
    reached = insert_worker.site_pose(q_online)
    assert np.linalg.norm(reached.translation() - X_WS.translation()) < 5e-3  # IK tolerance
    assert insert_worker.run("rot <| pos", start=(q, q_online, X_WT_online)).error is None


@pytest.mark.parametrize(
    "change, message",
    [({"starts": "sideways"}, "start distribution"), ({"ready_noise": -0.1}, "ready noise")],
)
def test_bad_start_settings_are_refused(change, message):
    with pytest.raises(ControllerError, match=message):
        WalkoutConfig(action="insert", **change).validate()
