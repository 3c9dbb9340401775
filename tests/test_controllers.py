"""The control basis on Baxter: controllers, their nullspace composition, real Drake runs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from ccb.basis import default_basis
from ccb.composition import Composition
from ccb.controllers import (
    FrameGoal,
    GoalRequest,
    PoseController,
    PositionController,
    RotationController,
    ScrewController,
    goals_for,
    make_controller,
    rotation_error,
)
from ccb.diagrams import compose as C
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError
from ccb.models.furniture import site_in_gripper
from ccb.nullspace import compose, nullspace_projector, pointwise_prediction
from ccb.settings import ComposerSettings
from ccb.stats import Outcome
from ccb.systems.kinematics import ArmKinematics

KIN = ArmKinematics("baxter", "right")
X_GF = RigidTransform([0.0, 0.0, -0.11])  # a column's bottom site, 11 cm past the fingertips
BASIS = default_basis()


def _basis_controller(name):
    spec = BASIS.controller(name)
    return make_controller(spec.kind, tolerance=spec.tolerance, **dict(spec.params))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.floats(0.0, 1.0), min_size=14, max_size=14))
def test_lower_priority_commands_leave_higher_tasks_unchanged_on_baxter(u):
    q = KIN.q_lo + np.array(u[:7]) * (KIN.q_hi - KIN.q_lo)
    goal_q = KIN.q_lo + np.array(u[7:]) * (KIN.q_hi - KIN.q_lo)
    frame = KIN.frame_state(q, X_GF)
    goal = KIN.frame_state(goal_q, X_GF)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = goal.R_WF, goal.p_WF
    rot, pos = RotationController().step(frame, X), PositionController().step(frame, X)
    N = nullspace_projector(rot.J)
    assert np.abs(rot.J @ N).max() < 1e-9
    top_only = compose([(rot.J, rot.dx)], formula="projection").dq
    both = compose([(rot.J, rot.dx), (pos.J, pos.dx)], formula="projection").dq
    assert np.abs(rot.J @ (both - top_only)).max() < 1e-9


def test_rotation_error_is_the_angle_axis_of_the_relative_rotation():
    R = RotationMatrix.MakeXRotation(0.3).multiply(RotationMatrix.MakeZRotation(-1.2))
    G = RotationMatrix.MakeYRotation(2.9)
    w = rotation_error(R.matrix(), G.matrix())
    aa = G.multiply(R.inverse()).ToAngleAxis()
    assert np.allclose(w, aa.angle() * aa.axis(), atol=1e-9)
    near_pi = rotation_error(np.eye(3), RotationMatrix.MakeZRotation(np.pi - 1e-8).matrix())
    assert np.linalg.norm(near_pi) == pytest.approx(np.pi, abs=1e-6)


def _single_controller_rate(name: str, n: int = 50) -> float:
    action = "screw" if name == "screw" else "insert"
    # The controller's own convergence, T = 300 updates, on the arm's kinematics: in the
    # dynamic plant the immovable target blocks most approaches from uniform starts, which is
    # the compositions' estimates' business (Tables I and II), not the controller's.
    config = WalkoutConfig(
        furniture="table" if action == "screw" else "swivel_chair", action=action,
        fidelity="kinematic",
    )  # fmt: skip
    worker = WalkoutWorker(config, controllers={name: _basis_controller(name)})
    results = [worker.run(Composition((name,)), i, seed=7) for i in range(n)]
    assert not [r.error for r in results if r.outcome == Outcome.FAILED]
    rate = float(np.mean([r.outcome == Outcome.MET for r in results]))
    print(f"{name}: {rate:.2f} of {n} kinematic walkouts met")
    return rate


@pytest.mark.parametrize(("name", "floor"), [("pos", 0.9), ("rot", 0.9), ("screw", 0.9)])
def test_single_controllers_converge_from_random_starts(name, floor):
    assert _single_controller_rate(name) >= floor


def test_the_pose_controller_converges_from_most_random_starts():
    # 6D pose meets joint-limit local minima from uniform starts (measured 0.60); see README.
    assert _single_controller_rate("pose") >= 0.45


@pytest.mark.parametrize("label", ["pos ◁ rot", "rot ◁ pos"])
def test_both_insert_orders_converge_often(label):
    worker = WalkoutWorker(WalkoutConfig())
    results = [worker.run(label, i, seed=3) for i in range(20)]
    met = np.mean([r.outcome == Outcome.MET for r in results])
    print(f"{label}: {met:.2f} of 20 dynamic walkouts met")
    assert met >= 0.4
    assert all(0.0 <= r.score <= 1.0 for r in results)


@pytest.fixture(scope="module")
def insert_diagram():
    comp = Composition.parse("pos ◁ rot")
    controllers = {n: _basis_controller(n) for n in comp.priority}
    return C.build_compose_diagram(Scenario(seed=0), comp, controllers)


def test_no_joint_passes_its_limit_on_any_logged_sample(insert_diagram):
    d = insert_diagram
    rng = np.random.default_rng(11)
    site = "column-base__0_90_180_270__conn_site1"
    X_GF_col = site_in_gripper(d.station.plant, d.station.parts["column"], site)
    for _ in range(3):
        context = d.CreateDefaultContext()
        q_goal = C.sample_start(d, context, rng, "column")
        q_start = C.sample_start(d, context, rng, "column")
        fs = d.kinematics.frame_state(q_goal, X_GF_col)
        X_WGoal = RigidTransform(RotationMatrix(fs.R_WF), fs.p_WF)
        kin = d.kinematics
        request = GoalRequest(FrameGoal(X_WGoal.GetAsMatrix4()), q_start, kin.q_lo, kin.q_hi)
        controllers = {name: system.controller for name, system in d.controllers.items()}
        C.set_goals(d, context, goals_for(controllers, request), X_GF_col)
        simulator = Simulator(d, context)
        simulator.Initialize()
        result = C.run_until_done(d, simulator, 200, record_q=True)
        q = result["q"]
        assert len(q) > 100
        # The command keeps 0.01 rad from every limit; contact can push a joint onto its limit,
        # which SAP holds as a compliant constraint (measured overshoot up to 5.4e-4 rad: the
        # column pressed w1 0.0105 rad past its held command; a command past a limit would
        # overshoot by more than the 0.01 rad margin).
        assert np.all(q >= KIN.q_lo - 1e-3) and np.all(q <= KIN.q_hi + 1e-3)


def test_screw_moves_only_the_wrist_roll_joint():
    # Without the composer's joint-centring task, which moves the redundant joints.
    comp, settings = Composition.parse("screw"), ComposerSettings(centering=0.0)
    d = C.build_compose_diagram(
        Scenario(seed=0, composer=settings), comp, {"screw": ScrewController()}
    )
    context = d.CreateDefaultContext()
    q_start = C.sample_start(d, context, np.random.default_rng(5), "column")
    goal = ScrewController().goal_from(q_start[6], KIN.q_lo[6], KIN.q_hi[6])
    C.set_goals(d, context, {"screw": goal}, RigidTransform())
    simulator = Simulator(d, context)
    simulator.Initialize()
    result = C.run_until_done(d, simulator, 100, record_q=True)
    assert result["met"]
    q = result["q"]
    assert np.abs(q[-1, 6] - q_start[6]) == pytest.approx(np.pi / 2, abs=0.05)
    x = d.composition.GetMyContextFromRoot(simulator.get_context()).get_discrete_state_vector()
    q_commanded = x.value()[7:14]
    assert np.abs(q_commanded[:6] - q_start[:6]).max() < 1e-12  # the command turns w2 only
    assert np.abs(q[:, :6] - q_start[:6]).max() < 1e-2  # [rad] the rest is PD reaction


def test_pointwise_prediction_is_one_when_decoupled_and_below_one_when_conflicting():
    q = np.array([0.2, -0.6, 0.3, 1.2, -0.4, 0.9, 0.5])
    on_axis = RigidTransform([0.0, 0.0, 0.05])  # a site on the wrist roll axis
    frame = KIN.frame_state(q, on_axis)
    goal = KIN.frame_state(q + 0.4, on_axis)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = goal.R_WF, goal.p_WF
    pos, rot = PositionController().step(frame, X), RotationController().step(frame, X)
    screw = ScrewController().step(frame, q[6] + 1.0)
    # Turning the wrist roll does not move a site on its axis: screw ◁ pos is decoupled.
    assert pointwise_prediction([(pos.J, pos.dx), (screw.J, screw.dx)]) == pytest.approx(1.0)
    conflict = pointwise_prediction([(rot.J, rot.dx), (pos.J, pos.dx)])
    assert 0.0 <= conflict < 0.99


def test_controllers_report_potentials_and_convergence():
    q = np.array([0.1, -0.5, 0.2, 1.0, 0.1, 0.8, -0.3])
    frame = KIN.frame_state(q, X_GF)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = frame.R_WF, frame.p_WF + [0.003, 0, 0]
    pos = PositionController().step(frame, X)
    assert pos.met and pos.phi == pytest.approx(0.5 * 0.003**2)
    assert pos.normalized == pytest.approx((0.003 / 0.005) ** 2)
    pose = PoseController().step(frame, X)
    assert pose.J.shape == (6, 7) and pose.met
    X[:3, 3] += [0.1, 0, 0]
    assert not PositionController().step(frame, X).met


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: make_controller("laser"), "unknown controller kind 'laser'"),
        (lambda: Composition.parse("pos ◁ pos"), "repeats"),
        (lambda: Composition.parse("screw ◁ pos").validate_for({"pos", "rot"}), "screw"),
        (lambda: PositionController(tolerance=-1.0), "positive"),
        (lambda: ScrewController(theta=6.2).goal_from(0.0, -3.059, 3.059), "limits"),
        (lambda: KIN.check_reachable(np.array([3.0, 0.0, 1.0]), X_GF), "outside"),
        (lambda: KIN.check_reachable(np.array([np.nan, 0.0, 1.0]), X_GF), "outside"),
    ],
)
def test_bad_input_is_a_typed_error(make, message):
    with pytest.raises(ControllerError, match=message):
        make()


def test_compose_cli_runs_and_reports_potentials(tmp_path):
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [
            sys.executable, "-m", "ccb.cli", "compose", "--furniture", "table",
            "--action", "screw", "--composition", "rot <| screw <| pos", "--seed", "1",
            "--steps", "40", "--json", str(tmp_path / "c.json"),
        ],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "c.json").read_text())
    assert report["composition"] == "rot ◁ screw ◁ pos"
    assert report["priority"] == ["pos", "screw", "rot"]
    assert set(report["log"]) == {"t", "pos", "screw", "rot"}
    assert 1 <= report["updates"] <= 40 and len(report["log"]["t"]) == report["updates"]
