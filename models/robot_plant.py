"""A robot description put into a MultibodyPlant: the station's robot, the control plant,
and the reduced plants a walkout simulates, all built at plant level.

Joints are frozen as the `manipulation` package's station freezes them: the joint is removed
and its two frames welded at the joint's pose for the frozen value (`freeze_joints`). A
walkout's plant (`add_arm_chain`) is the active arm alone: the arm's moving bodies, joints
and collision geometry copied from a robot plant whose other joints are frozen, hung on the
world where the frozen robot holds the arm's first joint; everything that cannot move is
left out, which makes a plant step about twice as cheap as the frozen robot's.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from contextlib import contextmanager

import numpy as np

from ccb.errors import ModelError
from ccb.models.model_cache import converted_model
from ccb.models.robot import ArmDescription, RobotDescription


def _model_file(robot: RobotDescription):
    """(the file Drake parses, effort limits by joint [N m or N], the URDF's mimic pairs)."""
    path = robot.model_path()
    if path.endswith(".urdf"):
        model = converted_model(path)
        return str(model.urdf), model.effort_limits, _mimics(model.urdf.read_text("utf-8"))
    return path, {}, []


def _mimics(urdf: str) -> list[tuple[str, str, float, float]]:
    """(follower, leader, multiplier, offset) of every <mimic> in a URDF."""
    pairs = []
    for joint in ET.fromstring(urdf).iterfind("joint"):
        mimic = joint.find("mimic")
        if mimic is not None:
            pairs.append(
                (
                    joint.get("name"),
                    mimic.get("joint"),
                    float(mimic.get("multiplier", 1.0)),
                    float(mimic.get("offset", 0.0)),
                )
            )
    return pairs


def joint_pose(joint, value: float):
    """X_FM of a revolute (angle [rad]) or prismatic (travel [m]) joint at `value`."""
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.math import RigidTransform, RotationMatrix

    if joint.type_name() == "revolute":
        return RigidTransform(RotationMatrix(AngleAxis(value, joint.revolute_axis())), [0, 0, 0])
    if joint.type_name() == "prismatic":
        return RigidTransform(np.asarray(joint.translation_axis()) * value)
    raise ModelError(f"cannot freeze joint {joint.name()!r} of type {joint.type_name()}")


def _actuators(plant, model) -> dict:
    """Joint name -> its actuator, of `model`. Before Finalize too, where Drake's
    GetJointActuatorIndices(model) is empty; the plant-wide list skips removed actuators,
    whose indices stay holes."""
    found = {}
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        if actuator.model_instance() == model:
            found[actuator.joint().name()] = actuator
    return found


def freeze_joints(plant, model, values: dict[str, float]) -> None:
    """Weld each joint named in `values` at its value (before Finalize, with no constraint
    declared: `_couplers_redeclared`), as a WeldJoint of the same name between the joint's
    frames; its actuator goes with it."""
    from pydrake.multibody.tree import WeldJoint

    actuators = _actuators(plant, model)
    for name, value in values.items():
        if not plant.HasJointNamed(name, model):
            raise ModelError(f"the robot has no joint {name!r} to freeze")
        joint = plant.GetJointByName(name, model)
        if joint.num_positions() == 0:
            continue
        X_FM = joint_pose(joint, float(value))
        parent, child = joint.frame_on_parent(), joint.frame_on_child()
        if name in actuators:
            plant.RemoveJointActuator(actuators[name])
        plant.RemoveJoint(joint)
        plant.AddJoint(WeldJoint(name, parent, child, X_FM))


@contextmanager
def _couplers_redeclared(plant, model, mimics, needed: bool):
    """Around removing joints of `model` (when `needed`): Drake removes a joint only while
    no constraint is declared, so the URDF's mimic couplers (`mimics`, which the parser
    declared) are removed before and declared again after, between joints that still move."""
    if not needed:
        yield
        return
    if plant.num_constraints() > len(mimics):
        raise ModelError("add the robot before any constraint: Drake freezes joints only then")
    for constraint in plant.GetConstraintIds():
        plant.RemoveConstraint(constraint)
    yield
    for follower, leader, gear, offset in mimics:
        a, b = (plant.GetJointByName(n, model) for n in (follower, leader))
        if a.num_positions() and b.num_positions():
            plant.AddCouplerConstraint(a, b, gear, offset)


def _check_names(plant, model, robot: RobotDescription) -> None:
    """A ModelError, one sentence, for a frame or joint the description names and the model
    lacks (Drake's own error is a traceback)."""
    what = f"the model of robot {robot.name!r} has no"
    if not plant.HasFrameNamed(robot.base_frame, model):
        raise ModelError(f"{what} base frame {robot.base_frame!r}")
    for arm in robot.arms:
        if not plant.HasFrameNamed(arm.gripper_frame, model):
            raise ModelError(f"{what} gripper frame {arm.gripper_frame!r} (arm {arm.name!r})")
    names = [*robot.freeze, *(n for a in robot.arms for n in (*a.joints, *a.fingers.joints))]
    for name in names:
        if not plant.HasJointNamed(name, model):
            raise ModelError(f"{what} joint {name!r}")


def _world_welds(plant, model) -> list:
    """The model's own welds to the world (a URDF's ``world`` link, as ROS models have),
    which the description's base_pose replaces."""
    world = plant.world_body().index()
    welds = [
        plant.get_joint(j)
        for j in plant.GetJointIndices(model)
        if plant.get_joint(j).parent_body().index() == world
    ]
    for joint in welds:
        if joint.type_name() != "weld":
            raise ModelError(f"the robot model's joint {joint.name()!r} to the world is no weld")
    return welds


def add_robot(plant, parser, robot: RobotDescription, frozen: dict[str, float] | None = None):
    """Add `robot` welded at its base pose, with PD-controlled arms and fingers, before
    Finalize; returns its model instance.

    Freezes the description's joints (and `frozen`, joint -> value), adds an actuator to
    every arm and finger joint that lacks one (effort limits from the model), gives every
    actuator its implicit PD gains (the arm's kp, kd; the fingers'), turns the robot's
    gravity off unless the description keeps it, and makes the neutral pose, fingers open,
    the default. The gripper frame G is added when the description offsets it.
    """
    from pydrake.multibody.tree import FixedOffsetFrame, PdControllerGains

    path, effort, mimics = _model_file(robot)
    (model,) = parser.AddModels(path) if "://" not in path else parser.AddModels(url=path)
    _check_names(plant, model, robot)
    welds, values = _world_welds(plant, model), {**robot.freeze, **(frozen or {})}
    with _couplers_redeclared(plant, model, mimics, bool(welds or values)):
        for joint in welds:
            plant.RemoveJoint(joint)
        plant.WeldFrames(
            plant.world_frame(),
            plant.GetFrameByName(robot.base_frame, model),
            robot.base_pose.transform(),
        )
        freeze_joints(plant, model, values)
    plant.set_gravity_enabled(model, robot.gravity)
    actuated = _actuators(plant, model)
    # The model's own actuators (a URDF's transmissions) drive fingers or arm joints.
    for arm in robot.arms:
        gains = PdControllerGains(p=arm.fingers.kp, d=arm.fingers.kd)
        for name, actuator in actuated.items():
            if name in arm.fingers.joints:
                actuator.set_controller_gains(gains)
    for arm in robot.arms:
        for name, q0 in zip(arm.joints, arm.neutral, strict=True):
            joint = plant.GetJointByName(name, model)
            if joint.num_positions() == 0:  # frozen
                continue
            joint.set_default_angle(q0)
            actuator = actuated.get(name)  # a URDF's transmission, else ours
            if actuator is None:
                actuator = plant.AddJointActuator(name, joint, effort.get(name, math.inf))
            actuator.set_controller_gains(PdControllerGains(p=arm.kp, d=arm.kd))
        f = arm.fingers
        for name, sign in zip(f.joints, f.signs, strict=True):
            joint = plant.GetJointByName(name, model)
            if joint.num_positions() == 0:
                continue
            joint.set_default_translation(sign * f.open)
            if name not in actuated:
                actuator = plant.AddJointActuator(name, joint, effort.get(name, math.inf))
                actuator.set_controller_gains(PdControllerGains(p=f.kp, d=f.kd))
        if not arm.gripper_offset.identity:
            tool = plant.GetFrameByName(arm.gripper_frame, model)
            plant.AddFrame(FixedOffsetFrame(arm.gripper, tool, arm.gripper_offset.transform()))
    return model


def others_frozen(robot: RobotDescription, arm: ArmDescription) -> dict[str, float]:
    """Every movable joint but `arm`'s, at its rest: other arms at neutral, fingers open."""
    values = {}
    for other in robot.arms:
        f = other.fingers
        values.update({n: s * f.open for n, s in zip(f.joints, f.signs, strict=True)})
        if other.name != arm.name:
            values.update(zip(other.joints, other.neutral, strict=True))
    return values


def control_plant(robot: RobotDescription):
    """The robot alone, finalized, for kinematics (no scene graph): controllers and IK compute
    poses and Jacobians on it, never on the simulated station, as `manipulation`'s
    controller plant does."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(time_step=0.0)
    add_robot(plant, Parser(plant), robot)
    plant.Finalize()
    return plant


def outboard_bodies(plant, joint) -> list:
    """The bodies `joint` carries: its child and everything attached beyond it."""
    children: dict = {}
    for j in plant.GetJointIndices():
        joint_j = plant.get_joint(j)
        children.setdefault(joint_j.parent_body().index(), []).append(joint_j.child_body())
    found, stack = [], [joint.child_body()]
    while stack:
        body = stack.pop()
        found.append(body)
        stack.extend(children.get(body.index(), []))
    return found


def filter_robot_collisions(plant, scene_graph, model, robot: RobotDescription, body=True):
    """Filter the robot's self-collisions that its coarse geometry gets wrong (after Finalize).

    Drake already filters bodies joined by a joint. We also filter all pairs within one arm
    and its gripper (an arm's coarse links meet each other within its joint limits), each
    arm against the description's `body_links` (their convex hulls fill the space the arms
    really pass), and the pairs that touch at the zero or the neutral pose, so an arm still
    collides with the other arm and everything that is not the robot. With `body` False,
    the arms keep colliding with the body links (a conservative check for sampled
    configurations).
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    def geometries(bodies):
        return [g for b in bodies for g in plant.GetCollisionGeometriesForBody(b)]

    context = plant.CreateDefaultContext()
    robot_geometries = set(geometries(plant.get_body(i) for i in plant.GetBodyIndices(model)))
    pairs = set()
    sg_context = scene_graph.CreateDefaultContext()
    for pose in ("zero", "neutral"):
        for arm in robot.arms:
            q_arm = np.zeros(arm.num_joints) if pose == "zero" else np.array(arm.neutral)
            for name, q in zip(arm.joints, q_arm, strict=True):
                joint = plant.GetJointByName(name, model)
                if joint.num_positions():
                    joint.set_angle(context, q)
        scene_graph.get_source_pose_port(plant.get_source_id()).FixValue(
            sg_context, plant.get_geometry_pose_output_port().Eval(context)
        )
        query = scene_graph.get_query_output_port().Eval(sg_context)
        for pair in query.ComputePointPairPenetration():
            if pair.id_A in robot_geometries and pair.id_B in robot_geometries:
                pairs.add((pair.id_A, pair.id_B))
    manager = scene_graph.collision_filter_manager()
    torso = geometries(plant.GetBodyByName(n, model) for n in robot.body_links)
    for arm in robot.arms:
        ids = geometries(outboard_bodies(plant, plant.GetJointByName(arm.joints[0], model)))
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ids)))
        if body and torso:
            manager.Apply(
                CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ids), GeometrySet(torso))
            )
    for a, b in pairs:
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(a), GeometrySet(b)))


def add_arm_chain(plant, robot: RobotDescription, arm: ArmDescription):
    """Add `arm` alone to `plant` (before Finalize): its moving bodies, their joints and
    collision geometry (no visuals), hung on the world where the robot, its other joints
    frozen (`others_frozen`), holds the arm's first joint; PD actuators on the arm's joints.
    Returns the new model instance, named after the robot; joint, body and frame names are
    the robot's."""
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import FixedOffsetFrame, RevoluteJoint, WeldJoint

    src = MultibodyPlant(time_step=0.0)
    scene_graph = SceneGraph()
    src.RegisterAsSourceForSceneGraph(scene_graph)
    source = add_robot(src, Parser(src), robot, others_frozen(robot, arm))
    src.Finalize()
    context = src.CreateDefaultContext()
    inspector = scene_graph.model_inspector()
    first = src.GetJointByName(arm.joints[0], source)
    moving = outboard_bodies(src, first)
    moving_ids = {b.index() for b in moving}
    model = plant.AddModelInstance(robot.name)
    bodies = {src.world_body().index(): plant.world_body()}
    for body in moving:
        bodies[body.index()] = plant.AddRigidBody(
            body.name(), model, body.default_spatial_inertia()
        )
        for g in src.GetCollisionGeometriesForBody(body):
            plant.RegisterCollisionGeometry(
                bodies[body.index()], inspector.GetPoseInFrame(g), inspector.GetShape(g),
                inspector.GetName(g).split("::")[-1], inspector.GetProximityProperties(g),
            )  # fmt: skip

    copies: dict = {}

    def frame_on(frame):  # once per frame: joints may share one
        if frame.index() not in copies:
            copies[frame.index()] = copy_frame(frame)
        return copies[frame.index()]

    def copy_frame(frame):
        body = frame.body()
        if body.index() in moving_ids:
            if frame.index() == body.body_frame().index():
                return bodies[body.index()].body_frame()
            X = frame.GetFixedPoseInBodyFrame()
            return plant.AddFrame(
                FixedOffsetFrame(frame.name(), bodies[body.index()].body_frame(), X)
            )
        X_WF = frame.CalcPoseInWorld(context)  # a frame on what cannot move: on the world
        return plant.AddFrame(FixedOffsetFrame(frame.name(), plant.world_frame(), X_WF, model))

    for j in src.GetJointIndices(source):
        joint = src.get_joint(j)
        if joint.child_body().index() not in moving_ids:
            continue
        F, M = frame_on(joint.frame_on_parent()), frame_on(joint.frame_on_child())
        if joint.type_name() == "weld":
            plant.AddJoint(WeldJoint(joint.name(), F, M, joint.X_FM()))
        elif joint.type_name() == "revolute":
            copy = plant.AddJoint(
                RevoluteJoint(joint.name(), F, M, joint.revolute_axis(), joint.default_damping())
            )
            copy.set_position_limits(joint.position_lower_limits(), joint.position_upper_limits())
            copy.set_velocity_limits(joint.velocity_lower_limits(), joint.velocity_upper_limits())
            copy.set_acceleration_limits(
                joint.acceleration_lower_limits(), joint.acceleration_upper_limits()
            )
            copy.set_default_angle(joint.get_default_angle())
        else:
            raise ModelError(f"the arm's joint {joint.name()!r} is a {joint.type_name()} joint")
    gripper = src.GetFrameByName(arm.gripper, source)
    if not plant.HasFrameNamed(arm.gripper, model):
        frame_on(gripper)
    actuators = _actuators(src, source)  # the robot's: their effort limits and gains
    for name in arm.joints:
        robot_actuator = actuators[name]
        actuator = plant.AddJointActuator(
            name, plant.GetJointByName(name, model), robot_actuator.effort_limit()
        )
        actuator.set_controller_gains(robot_actuator.get_controller_gains())
    plant.set_gravity_enabled(model, robot.gravity)
    return model
