"""Dynamic and kinematic walkouts are two real code paths that must agree on insert, and
the reduced plant a dynamic walkout runs is exactly the full one where it matters."""

import numpy as np
import pytest
from pydrake.geometry import Role

from ccb.basis import default_basis
from ccb.composition import Composition
from ccb.diagrams.runner import estimate
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError


def test_dynamic_and_kinematic_insert_estimates_agree_within_their_intervals():
    tables = {
        fidelity: estimate(
            default_basis(), "insert", fidelity=fidelity, n=24, seed=5, workers=1, progress=False
        )
        for fidelity in ("dynamic", "kinematic")
    }
    dynamic = {e.label: e for e in tables["dynamic"].estimates}
    kinematic = {e.label: e for e in tables["kinematic"].estimates}
    assert set(dynamic) == set(kinematic) == {"pos ◁ rot", "rot ◁ pos"}
    for label, d in dynamic.items():
        k = kinematic[label]
        print(f"{label}: dynamic {d.p_hat:.3f} {d.ci95}, kinematic {k.p_hat:.3f} {k.ci95}")
        assert d.ci95[0] <= k.p_hat <= d.ci95[1] and k.ci95[0] <= d.p_hat <= k.ci95[1]


def test_the_reduced_run_plant_has_the_full_plants_kinematics_inertia_and_contact_geometry():
    """A run folds the static links into the base and drops what nothing can touch: the arm,
    its mass matrix and every geometry that can meet another stay exactly as in the full
    (sampler's) plant."""
    worker = WalkoutWorker(WalkoutConfig())
    run = worker._simulation(Composition.parse("pos ◁ rot"))
    full, reduced = (worker._checker, worker._checker_context), (run.diagram, run.context)
    assert reduced[0].plant.num_bodies() < full[0].plant.num_bodies()
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(worker.kinematics.q_lo, worker.kinematics.q_hi)
        X_WT = worker._target_pose(q)
        seen = []
        for d, context in (full, reduced):
            plant_context = d.plant.GetMyMutableContextFromRoot(context)
            d.plant.SetPositions(plant_context, d.arm, q)
            d.set_target_pose(plant_context, X_WT)
            query = d.GetOutputPort("query_object").Eval(context)
            inspector = query.inspector()
            poses = sorted(
                tuple(query.GetPoseInWorld(g).GetAsMatrix34().ravel().round(9))
                for g in inspector.GetAllGeometryIds(Role.kProximity)
                if not d.plant.IsAnchored(d.plant.GetBodyFromFrameId(inspector.GetFrameId(g)))
                or d.plant.GetBodyFromFrameId(inspector.GetFrameId(g)).model_instance() != d.arm
            )  # the moving robot geometry, the held part and the target
            gripper = d.plant.GetFrameByName("right_gripper", d.arm)
            seen.append((gripper.CalcPoseInWorld(plant_context).GetAsMatrix4(), poses,
                         d.plant.CalcMassMatrix(plant_context)))  # fmt: skip
        (X_a, poses_a, M_a), (X_b, poses_b, M_b) = seen
        np.testing.assert_allclose(X_a, X_b, atol=1e-12)
        np.testing.assert_allclose(M_a, M_b, atol=1e-10)
        assert len(poses_a) == len(poses_b) > 0
        np.testing.assert_allclose(np.array(poses_a), np.array(poses_b), atol=1e-8)


def test_the_walkout_time_step_divides_the_update_period():
    WalkoutConfig(time_step=0.01).validate()
    WalkoutConfig(time_step=0.05).validate()
    with pytest.raises(ControllerError, match="must divide the controller period"):
        WalkoutConfig(time_step=0.02).validate()


def _trajectory(worker, label, start):
    """The walkout's outcome and the arm's angles [rad] at each of its update instants."""
    path = []
    return worker.run(label, start=start, path=path).outcome, np.array(path)


def test_the_long_walkout_step_follows_a_fine_step():
    """dt = 0.05 s (one plant step per update, the default) against dt = 0.002 s, from the
    same ready starts: the same outcome, and the arm's path at the update instants within
    0.05 rad of the reference (median under 0.02 rad)."""
    fine = WalkoutWorker(WalkoutConfig(time_step=0.002, starts="ready"))
    coarse = WalkoutWorker(WalkoutConfig(starts="ready"))
    assert coarse.config.time_step == 0.05
    errors = []
    for label in ("pos ◁ rot", "rot ◁ pos"):
        for i in range(5):
            start = fine.sample(np.random.default_rng(100 + i))
            (a, path_a), (b, path_b) = (
                _trajectory(fine, label, start),
                _trajectory(coarse, label, start),
            )
            assert a == b, (label, i, a, b)
            m = min(len(path_a), len(path_b))
            errors.append(float(np.abs(path_a[:m] - path_b[:m]).max()))
    print("largest joint error per walkout [rad]:", np.round(errors, 4))
    assert np.median(errors) < 0.02 and max(errors) < 0.05


def test_a_command_acts_within_the_plant_step_of_its_update():
    """With the plant step as long as the period, the command of the update at t = 0 moves
    the arm by t = 0.05 s (no period of delay), towards the command's end point."""
    worker = WalkoutWorker(WalkoutConfig(starts="ready"))
    start = worker.sample(np.random.default_rng(0))
    run = worker._simulation(Composition.parse("pos ◁ rot"))
    worker.run("pos ◁ rot", start=start)  # sets goals and the start; then replay one period
    d, context = run.diagram, run.context
    context.SetTime(0.0)
    d.plant.SetPositions(run.plant_context, d.arm, start[0])
    d.plant.SetVelocities(run.plant_context, d.arm, np.zeros(7))
    run.simulator.clear_monitor()
    run.simulator.Initialize()
    run.simulator.AdvanceTo(0.05)
    q = d.plant.GetPositions(run.plant_context, d.arm)
    x = d.composer.GetMyContextFromRoot(context).get_discrete_state_vector().value()
    q_from, q_to = x[:7], x[7:14]
    np.testing.assert_allclose(q_from, start[0], atol=1e-12)
    moved, commanded = q - q_from, q_to - q_from
    assert np.linalg.norm(commanded) > 1e-3
    # Most of the commanded step is made within the one plant step, in its direction.
    assert moved @ commanded / (commanded @ commanded) > 0.5
