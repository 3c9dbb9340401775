"""The `clearance` controller (signed distances) and its Drake witnesses, on a real plant.

The scene is the table's screw walkout plant (`WalkoutDiagram` without a composition: the
whole robot, its other joints frozen): the right arm holds leg0, and the table top (a box)
is placed, tilted, beside or below the hand so the witness pairs are unique (no face
parallel to a face, no edge switch within a finite-difference step).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw

from ccb.clearance import ClearanceController
from ccb.composer import Composer, Progress
from ccb.controllers import (
    CONTROLLER_KINDS,
    FrameGoal,
    FrameState,
    GoalRequest,
    PositionController,
    Witnesses,
    make_controller,
)
from ccb.errors import ControllerError
from ccb.nullspace import DEFAULT_THRESHOLD
from ccb.settings import ComposerSettings

H = 1e-6  # [rad] the finite-difference step on each arm joint
N = 7


def _frame(d, rows, n=N) -> FrameState:
    q = np.zeros(n)
    return FrameState(np.eye(3), np.zeros(3), np.zeros((6, n)), q, Witnesses(d, rows))


# --- the maths, no Drake -----------------------------------------------------------------


def test_registered_and_not_compiled():
    c = make_controller("clearance", tolerance=0.03, influence=0.05)
    assert CONTROLLER_KINDS["clearance"] is ClearanceController
    assert c.safe == pytest.approx(0.02) and c.tolerance == 0.05 - c.safe
    assert c.kernel is None and not c.compiled
    site = FrameGoal(np.eye(4))
    request = GoalRequest(site, np.zeros(N), -np.ones(N), np.ones(N))
    assert c.goal(request) is site  # carried, unused


@pytest.mark.parametrize("safe", [0.01, 0.015, 0.0])  # [m]
def test_normalized_is_at_most_one_exactly_when_every_distance_is_safe(safe):
    rng = np.random.default_rng(0)
    c = ClearanceController(influence=0.05, safe=safe)
    below = np.nextafter(c.safe, -1.0)  # one float under d_safe
    if safe == 0.015:  # where d₀ − d rounds onto the tolerance: φ̃ is nudged above 1
        assert c.influence - below == c.tolerance
    for _ in range(300):
        k = int(rng.integers(0, 6))
        d = rng.uniform(-0.02, 0.08, k)
        if k and rng.random() < 0.3:  # on the boundary, or one float below it
            d[0] = (c.safe, below)[int(rng.integers(2))]
        t = c.step(_frame(d, rng.normal(size=(k, N))))
        safe = bool(np.all(d >= c.safe))
        assert (t.normalized <= 1.0) == safe == t.met
        e = np.maximum(c.influence - d, 0.0)  # [m] the shortfalls
        assert t.phi == pytest.approx(0.5 * float(e @ e), rel=1e-12, abs=1e-18)
        expected = float(e.max(initial=0.0) / c.tolerance) ** 2
        if safe or expected > 1.0:  # else rounded onto 1, and nudged above it
            assert t.normalized == pytest.approx(expected, rel=1e-12, abs=1e-18)


def test_rows_are_the_active_pairs_with_capped_steps():
    c = ClearanceController(influence=0.05, safe=0.01, gain=0.5, max_step=0.01)
    rng = np.random.default_rng(1)
    d = np.array([0.045, 0.2, -0.01, 0.05, 0.03])  # active: 0, 2, 4 (0.05 is not inside)
    rows = rng.normal(size=(5, N))
    t = c.step(_frame(d, rows), None)
    np.testing.assert_array_equal(t.J, rows[[0, 2, 4]])
    np.testing.assert_allclose(t.dx, [0.5 * 0.005, 0.01, 0.5 * 0.02], rtol=1e-12)
    assert not t.met  # -0.01 < safe
    far = c.step(_frame([0.2, 0.06], rows[:2]))
    np.testing.assert_array_equal(far.J, np.zeros((1, N)))
    np.testing.assert_array_equal(far.dx, np.zeros(1))
    assert far.met and far.phi == 0.0 and far.normalized == 0.0
    none = c.step(_frame(np.empty(0), np.empty((0, N))))
    assert none.J.shape == (1, N) and none.met
    nan = c.step(_frame([math.nan, 0.02], rows[:2]))
    assert not nan.met and np.isnan(nan.J).all() and math.isnan(nan.normalized)


@pytest.mark.parametrize(
    "params",
    [
        dict(safe=0.05),
        dict(safe=0.08),
        dict(safe=-0.01),
        dict(safe=math.nan),
        dict(influence=-0.05),
        dict(influence=math.nan),
        dict(influence=0.0),
        dict(tolerance=0.06),
        dict(tolerance=-0.01),
        dict(tolerance=0.03, safe=0.01),
        dict(gain=0.0),
        dict(gain=1.5),
        dict(max_step=-0.01),
        dict(max_step=math.inf),
    ],
)
def test_bad_parameters_are_one_sentence_errors(params):
    with pytest.raises(ControllerError) as e:
        make_controller("clearance", **params)
    message = str(e.value)
    assert "\n" not in message and message.count(". ") == 0 and "clearance" in message


def test_bad_inputs_are_one_sentence_errors():
    c = ClearanceController()
    plain = FrameState(np.eye(3), np.zeros(3), np.zeros((6, N)), np.zeros(N))
    for frame in (plain, "frame", _frame([0.01], np.zeros((1, 5)))):
        with pytest.raises(ControllerError):
            c.step(frame)
    for d, rows in (([0.01, 0.02], np.zeros((1, N))), ([0.01], np.zeros(N)), ("x", [[1.0]])):
        with pytest.raises(ControllerError):
            Witnesses(d, rows)


def test_the_composer_takes_several_rows_and_the_zero_row():
    """Both orders compose: the higher task gets what it asks (exact projectors), and the
    zero row of a clearance with no active pair leaves the other task's step as if alone."""
    rng = np.random.default_rng(2)
    composer = Composer(-np.full(N, 3.0), np.full(N, 3.0), 2.0, ComposerSettings(centering=0.0))
    pos = PositionController()
    other = pos.step(
        FrameState(np.eye(3), np.zeros(3), rng.normal(size=(6, N)), np.zeros(N)),
        FrameGoal(RigidTransform([0.01, -0.005, 0.004]).GetAsMatrix4()),
    )
    c = ClearanceController()
    clearance = c.step(_frame([0.02, 0.03, 0.3], rng.normal(size=(3, N))))
    assert clearance.J.shape == (2, N)
    for high, low in ((clearance, other), (other, clearance)):
        dq = composer.step([high, low], np.zeros(N), Progress())
        np.testing.assert_allclose(high.J @ dq, high.dx, atol=1e-12)
    zero = c.step(_frame([0.3], rng.normal(size=(1, N))))
    alone = composer.step([other], np.zeros(N), Progress())
    for steps in ([zero, other], [other, zero]):
        np.testing.assert_allclose(composer.step(steps, np.zeros(N), Progress()), alone, atol=1e-15)


# --- Drake: witnesses on the walkout plant --------------------------------------------


@pytest.fixture(scope="module")
def scene():
    from ccb.diagrams.walkout import WalkoutConfig, WalkoutDiagram, connect_task
    from ccb.models.furniture import site_in_gripper
    from ccb.systems.kinematics import ArmKinematics

    config = WalkoutConfig(furniture="table", action="screw")
    task = connect_task(config.furniture, "screw")
    diagram = WalkoutDiagram(config, task)
    plant = diagram.plant
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    arm = config.robot.arm(config.arm)
    kin = ArmKinematics(config.robot, config.arm)
    X_GF = site_in_gripper(plant, diagram.part_body.model_instance(), task.part_site)
    torso = [plant.GetBodyByName(n, diagram.arm) for n in config.robot.body_links]
    return dict(
        diagram=diagram, plant=plant, context=plant_context, arm=arm, kin=kin, X_GF=X_GF,
        torso=torso, q=np.array(arm.neutral),
    )  # fmt: skip


def _query(scene, influence, obstacles=None, exclude=()):
    from ccb.systems.clearance import ClearanceQuery

    d = scene["diagram"]
    obstacles = [d.target_body] if obstacles is None else obstacles
    return ClearanceQuery(
        scene["plant"], d.scene_graph, scene["arm"].joints, obstacles, influence,
        exclude=exclude,
    )  # fmt: skip


def _place(scene, q, X_WT):
    d = scene["diagram"]
    scene["plant"].SetPositions(scene["context"], d.arm, q)
    d.set_target_pose(scene["context"], X_WT)


def _beside_hand(scene) -> RigidTransform:
    """The table top tilted beside the hand and the leg, a few cm off (pairs of the hand,
    gripper, fingers and leg against the box, none touching)."""
    _place(scene, scene["q"], RigidTransform([5.0, 0.0, 0.0]))
    p = scene["plant"].GetFrameByName("right_gripper").CalcPoseInWorld(scene["context"])
    tilt = RollPitchYaw(0.3, math.pi / 2 - 0.35, 0.2)  # [rad] no face parallel to the links
    return RigidTransform(tilt, p.translation() + [0.14, 0.0, -0.1])  # [m]


def _shape(scene, g) -> str:
    return type(scene["diagram"].scene_graph.model_inspector().GetShape(g)).__name__


def test_rows_match_finite_differences_of_the_distances(scene):
    """Central differences of each kept pair's distance (the same geometry pair, recomputed)
    against its row. Box-box pairs are analytic in Drake and agree to ~1e-10 (the
    differences' own error), which pins the witness point's frame and the arm's columns;
    pairs with a cylinder or a mesh (its convex hull) go through GJK, whose witness point is
    off by a little (measured up to 0.2 % of the row, 0.7 % for two cylinders), hence the
    looser bound on those."""
    query = _query(scene, 0.12, [scene["diagram"].target_body, *scene["torso"]])
    q = scene["q"]
    _place(scene, q, _beside_hand(scene))
    w = query.witnesses(scene["context"])
    pairs = query.pairs(scene["context"])
    assert len(pairs) >= 3 and np.all(w.d > 0.005)  # no pair near touching
    port = scene["plant"].get_geometry_query_input_port()
    shapes = set()
    for i, (pair, g, _) in enumerate(pairs):
        fd = np.empty(N)
        for j in range(N):
            d = []
            for s in (H, -H):
                qq = q.copy()
                qq[j] += s
                scene["plant"].SetPositions(scene["context"], scene["diagram"].arm, qq)
                found = port.Eval(scene["context"]).ComputeSignedDistancePairClosestPoints(
                    pair.id_A, pair.id_B
                )
                d.append(found.distance)
            fd[j] = (d[0] - d[1]) / (2 * H)
        scene["plant"].SetPositions(scene["context"], scene["diagram"].arm, q)
        other = pair.id_B if g == pair.id_A else pair.id_A
        shape = (_shape(scene, g), _shape(scene, other))
        shapes.add(shape)
        bound = 1e-8 if shape == ("Box", "Box") else 0.02 * np.linalg.norm(w.rows[i])
        assert np.abs(fd - w.rows[i]).max() <= bound, (shape, fd, w.rows[i])
        assert np.linalg.norm(w.rows[i]) > 1e-3  # a row that moves the pair
    assert {("Box", "Box"), ("Cylinder", "Box"), ("Cylinder", "Mesh")} <= shapes


def test_gradient_of_phi_matches_finite_differences(scene):
    c = ClearanceController(influence=0.06, safe=0.01)
    query = _query(scene, c.influence)
    q = scene["q"]
    _place(scene, q, _beside_hand(scene))

    def phi(q):
        scene["plant"].SetPositions(scene["context"], scene["diagram"].arm, q)
        w = query.witnesses(scene["context"])
        e = np.maximum(c.influence - w.d, 0.0)
        return 0.5 * float(e @ e), w

    phi0, w = phi(q)
    assert phi0 > 0
    grad = -np.maximum(c.influence - w.d, 0.0) @ w.rows  # [m²/rad]
    fd = np.array([(phi(q + H * u)[0] - phi(q - H * u)[0]) / (2 * H) for u in np.eye(N)])
    # GJK's witnesses, as in the rows' test: 1 % of the gradient (measured 0.1 %).
    np.testing.assert_allclose(fd, grad, rtol=0, atol=0.01 * np.linalg.norm(grad))
    assert c.step(_frame(w.d, w.rows)).phi == pytest.approx(phi0, rel=1e-12)


def _frame_at(scene, q, query) -> FrameState:
    scene["plant"].SetPositions(scene["context"], scene["diagram"].arm, q)
    frame = scene["kin"].frame_state(q, scene["X_GF"])
    witnesses = query.witnesses(scene["context"])
    return FrameState(frame.R_WF, frame.p_WF, frame.J_WF, frame.q, witnesses)


def test_the_higher_task_gets_what_it_asks(scene):
    kin = scene["kin"]
    composer = Composer(kin.q_lo, kin.q_hi, kin.v_max)
    # Two active pairs of different links: rows of one link's several geometries are nearly
    # parallel (the fingers' two boxes), which damping would shorten.
    c, pos = ClearanceController(influence=0.042, safe=0.01), PositionController()
    query = _query(scene, c.influence)
    q = scene["q"]
    _place(scene, q, _beside_hand(scene))
    frame = _frame_at(scene, q, query)
    goal = FrameGoal(RigidTransform(frame.p_WF + [0.1, 0.02, -0.05]).GetAsMatrix4())
    clearance, position = c.step(frame), pos.step(frame, goal)
    assert clearance.J.shape == (2, N)
    for high, low in ((position, clearance), (clearance, position)):
        assert np.linalg.svd(high.J, compute_uv=False).min() > DEFAULT_THRESHOLD  # undamped
        dq = composer.step([high, low], q, Progress())
        np.testing.assert_allclose(high.J @ dq, high.dx, atol=1e-10)
        alone = composer.step([high], q, Progress())
        assert np.linalg.norm(dq - alone) > 1e-3 * np.linalg.norm(alone)  # the lower one acts


def _approach(scene, c: ClearanceController | None, updates: int = 60) -> tuple[float, float]:
    """Pull the held leg's site into the table top with a position task, under a clearance
    when asked; (the smallest distance seen [m], the first one)."""
    kin = scene["kin"]
    composer = Composer(kin.q_lo, kin.q_hi, kin.v_max)
    pos = PositionController()
    query = _query(scene, 1.0)  # every pair, to measure; the controller keeps its own d₀
    q = scene["q"].copy()
    board = RigidTransform(RollPitchYaw(0.25, -0.2, 0.3), kin.gripper_pose(q).translation())
    X_WT = board.multiply(RigidTransform([0.0, 0.0, -0.42]))  # 10 cm below the leg's end
    _place(scene, q, X_WT)
    goal = FrameGoal(X_WT.GetAsMatrix4())  # the board's centre: inside the box
    progress, seen = Progress(), []
    for _ in range(updates):
        frame = _frame_at(scene, q, query)
        seen.append(frame.witnesses.d.min())
        steps = [pos.step(frame, goal)]
        if c is not None:  # it ignores the pairs beyond its own d₀
            steps.insert(0, c.step(frame))
        q = q + composer.step(steps, q, progress)
        if progress.done:
            break
    scene["plant"].SetPositions(scene["context"], scene["diagram"].arm, q)
    seen.append(query.witnesses(scene["context"]).d.min())
    return min(seen), seen[0]


@pytest.mark.parametrize("influence", [0.05, 0.03])
def test_a_scripted_approach_keeps_the_safe_distance(scene, influence):
    """Kinematically, as a kinematic walkout (q += the composed step), `clearance` over a
    position task that pulls the held leg's site into the table top. 1 mm of slack: the
    composed step is first order, and a witness point moving up to ~2 cm on an arc of a
    ~0.3 m radius strays ~0.7 mm from the straight line it was planned on. d₀ = 0.03 m leaves
    2 cm (one position step) above d_safe: a pair entering d₀ cannot pass d_safe in one
    update (with 5 mm it dips to 9.6 mm, measured)."""
    alone, start = _approach(scene, None)
    c = ClearanceController(influence=influence, safe=0.01)
    guarded, start_guarded = _approach(scene, c)
    assert start == start_guarded and start > influence  # it starts outside the influence
    assert alone < 0.0  # unguarded, the leg goes into the board
    assert c.safe - 1e-3 <= guarded < influence  # guarded, it came near and kept off


# --- Drake: a one-joint plant, for exact rows and the refusals -------------------------


def _pendulum(link_shape):
    """A link on a revolute joint about y, with `link_shape` 0.5 m out along x, over a
    ground half space at z = −0.2 m, and a post welded to the link."""
    from pydrake.geometry import HalfSpace
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
    from pydrake.multibody.tree import RevoluteJoint, SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    inertia = SpatialInertia.SolidSphereWithMass(1.0, 0.1)
    link, post = plant.AddRigidBody("link", inertia), plant.AddRigidBody("post", inertia)
    plant.AddJoint(RevoluteJoint("j", plant.world_frame(), link.body_frame(), [0.0, 1.0, 0.0]))
    plant.WeldFrames(link.body_frame(), post.body_frame())
    friction = CoulombFriction(1.0, 1.0)
    plant.RegisterCollisionGeometry(link, RigidTransform([0.5, 0, 0]), link_shape, "a", friction)
    ground = HalfSpace.MakePose([0.0, 0.0, 1.0], [0.0, 0.0, -0.2])
    plant.RegisterCollisionGeometry(plant.world_body(), ground, HalfSpace(), "ground", friction)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    return plant, scene_graph, link, post, plant.GetMyMutableContextFromRoot(context), diagram


def test_a_sphere_over_the_ground_has_its_analytic_row():
    """d = 0.15 − 0.5 sin θ [m] for a 5 cm ball 0.5 m out, so ∂d/∂θ = −0.5 cos θ [m/rad]."""
    from pydrake.geometry import Sphere

    from ccb.systems.clearance import ClearanceQuery

    plant, scene_graph, link, _, context, diagram = _pendulum(Sphere(0.05))
    query = ClearanceQuery(plant, scene_graph, ["j"], [plant.world_body()], 0.1, moving=[link])
    for theta in (0.15, 0.25, 0.35):  # [rad] d from 7.5 cm to −2 cm (penetrating)
        plant.GetJointByName("j").set_angle(context, theta)
        w = query.witnesses(context)
        np.testing.assert_allclose(w.d, [0.15 - 0.5 * math.sin(theta)], atol=1e-12)
        np.testing.assert_allclose(w.rows, [[-0.5 * math.cos(theta)]], atol=1e-12)
    plant.GetJointByName("j").set_angle(context, -0.5)  # up, 0.39 m off: beyond d₀
    assert query.witnesses(context).rows.shape == (0, 1)


def test_bad_queries_are_refused_at_construction():
    from pydrake.geometry import Box, Sphere

    from ccb.systems.clearance import ClearanceQuery

    plant, scene_graph, link, post, _, _ = _pendulum(Box(0.1, 0.1, 0.1))
    world = plant.world_body()
    cases = [
        (dict(obstacles=[world]), "HalfSpace"),  # Drake has no box-half-space distance
        (dict(obstacles=[post]), "moves with the arm"),
        (dict(obstacles=[link]), "both moving and an obstacle"),
        (dict(obstacles=[world], joints=["nope"]), "no joint"),
        (dict(obstacles=[world], influence=-1.0), "positive"),
        (dict(obstacles=[world], exclude=[(world, link)]), "not a moving body"),
        (dict(obstacles=[world], exclude=[link]), "excluded pair"),
        (dict(obstacles=["table"]), "bodies of the plant"),
        (dict(obstacles=[]), "moving bodies and obstacle"),
    ]
    for change, words in cases:
        args = dict(joints=["j"], obstacles=[world], influence=0.1, moving=[link]) | change
        with pytest.raises(ControllerError, match=words) as e:
            ClearanceQuery(plant, scene_graph, **args)
        assert "\n" not in str(e.value)
    with pytest.raises(ControllerError, match="SceneGraph"):
        ClearanceQuery(plant, None, ["j"], [world], 0.1)
    # The box excluded against the ground is not queried, so nothing to refuse.
    ClearanceQuery(plant, scene_graph, ["j"], [world], 0.1, moving=[link], exclude=[(link, world)])
    plant, scene_graph, link, _, _, _ = _pendulum(Sphere(0.05))
    ClearanceQuery(plant, scene_graph, ["j"], [plant.world_body()], 0.1)  # sphere: supported


# --- in a diagram: the WitnessSystem feeding a composition ------------------------------


def _clearance_walkout(influence: float = 0.3):
    from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker

    controllers = {"pos": PositionController(tolerance=0.005), "clearance": ClearanceController(
        influence=influence, safe=0.01)}  # fmt: skip
    return WalkoutWorker(WalkoutConfig(furniture="table", action="screw"), controllers=controllers)


def test_a_walkout_diagram_feeds_the_clearance_its_witnesses():
    """The composition's ControllerSystem reads the WitnessSystem's output, which is the
    query's witnesses at the diagram's state: the arm's and the held leg's pairs against the
    target (the table top), but not the leg against it (the action's own contact)."""
    from ccb.composition import Composition
    from ccb.diagrams.walkout import WalkoutDiagram
    from ccb.systems.clearance import ClearanceQuery
    from ccb.systems.composition import CompiledComposition

    worker = _clearance_walkout()
    config, task = worker.config, worker.task
    diagram = WalkoutDiagram(config, task, Composition.parse("pos ◁ clearance"), worker.controllers)
    assert not isinstance(diagram.composer, CompiledComposition)  # a Python step
    context = diagram.CreateDefaultContext()
    plant_context = diagram.plant.GetMyMutableContextFromRoot(context)
    arm = config.robot.arm(config.arm)
    q = np.array(arm.neutral)
    diagram.plant.SetPositions(plant_context, diagram.arm, q)
    X_WG = diagram.plant.GetFrameByName(arm.gripper).CalcPoseInWorld(plant_context)
    tilt = RollPitchYaw(0.3, math.pi / 2 - 0.35, 0.2)  # as `_beside_hand`: unique pairs
    diagram.set_target_pose(
        plant_context, RigidTransform(tilt, X_WG.translation() + [0.14, 0, -0.1])
    )
    site = FrameGoal(np.eye(4))
    diagram.GetInputPort("goal_pos").FixValue(context, AbstractValue.Make(site))
    diagram.GetInputPort("goal_clearance").FixValue(context, AbstractValue.Make(site))
    diagram.GetInputPort("grasp").FixValue(context, AbstractValue.Make(RigidTransform()))
    system = diagram.controllers["clearance"]
    task_step = system.task(system.GetMyContextFromRoot(context))
    expected = ClearanceQuery(
        diagram.plant, diagram.scene_graph, arm.joints, [diagram.target_body], 0.3,
        exclude=[(diagram.part_body, diagram.target_body)],
    ).witnesses(plant_context)  # fmt: skip
    active = expected.d < 0.3
    assert active.sum() >= 2
    np.testing.assert_allclose(task_step.J, expected.rows[active], atol=1e-12)
    everything = ClearanceQuery(
        diagram.plant, diagram.scene_graph, arm.joints, [diagram.target_body], 0.3
    ).witnesses(plant_context)
    assert len(everything.d) > len(expected.d)  # the leg's own pairs, left out


@pytest.mark.parametrize("fidelity", ["dynamic", "kinematic"])
def test_a_walkout_runs_a_composition_with_clearance(fidelity):
    """A real walkout of pos under clearance from a sampled start (dynamic: Simulator, SAP,
    dt 0.05 s; kinematic: the witnesses from the sampler's plant) ends in an outcome (met,
    partial or bad progress), not a fault."""
    from dataclasses import replace

    from ccb.diagrams.walkout import WalkoutWorker

    worker = _clearance_walkout(influence=0.05)
    worker = WalkoutWorker(
        replace(worker.config, fidelity=fidelity), controllers=worker.controllers
    )
    for index in range(2):
        result = worker.run("pos ◁ clearance", index=index, seed=3)
        assert result.outcome.value in ("met", "partial", "bad_progress"), result
        assert result.updates >= 1


def test_the_station_refuses_a_clearance_it_cannot_feed():
    from ccb.diagrams.compose import build_compose_diagram
    from ccb.diagrams.scenario import load_scenario

    controllers = {"pos": PositionController(tolerance=0.01), "clearance": ClearanceController()}
    with pytest.raises(ControllerError, match="does not feed signed distances") as e:
        build_compose_diagram(load_scenario(), "pos ◁ clearance", controllers)
    assert "\n" not in str(e.value)
