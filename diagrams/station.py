"""The station: a robot, the work table and one piece of furniture in a discrete SAP plant.

`build_station(scenario)` returns a `Station`, a Diagram with named ports, per arm <arm> of
the scenario's robot description (Baxter: right and left; the Panda: panda):

inputs
  <arm>_arm_desired_state    [q (n) rad, v (n) rad/s], the arm's joints base to tip
  <arm>_gripper_position     finger opening [m], the description's closed .. open
outputs
  <arm>_arm_state            measured [q, v]
  plant_state, body_poses, query_object, contact_results

The grasp and connection welds are declared before Finalize, at canonical offsets, and
`Station.CreateDefaultContext()` starts them inactive; `station.welds` switches them.
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Context_, Diagram, DiagramBuilder
from pydrake.systems.primitives import MatrixGain, Multiplexer

from ccb.checks import is_finite
from ccb.diagrams.recording import check_meshcat
from ccb.diagrams.scenario import Scenario
from ccb.errors import ControllerError, ModelError, ScenarioError
from ccb.io import check_outputs
from ccb.models.furniture import (
    FurnitureSpec,
    add_furniture,
    load_furniture,
    make_parser,
    work_table_sdf,
)
from ccb.models.robot import RobotDescription
from ccb.models.robot_plant import add_robot, filter_robot_collisions

LIMIT_SLACK = 1e-6  # [rad] a held pose may lie this far outside a joint limit


def _context(context, what: str = "a station context"):
    """`context` if it is a Drake Context (Drake aborts the process on None), else a
    ModelError; whose context it is, the system that takes it checks (`_mine`)."""
    if not isinstance(context, Context_[float]):
        raise ModelError(
            f"{what} must be a Drake Context (station.CreateDefaultContext()), not {context!r}"
        )
    return context


def _mine(system, context):
    """`system`'s own context within `context` (its own, or a diagram's around it), or a
    ModelError when `context` belongs to another system."""
    try:
        return system.GetMyMutableContextFromRoot(_context(context))
    except RuntimeError:
        raise ModelError(
            f"the context given is not of {system.get_name()} nor of a diagram that holds it"
        ) from None


@dataclass(frozen=True)
class Weld:
    """One declared weld constraint: frame P on body A coincides with frame Q on body B."""

    name: str  # "grasp/right/column" or "connect/column/base"
    id: object  # MultibodyConstraintId


@dataclass(frozen=True)
class GraspWeld:
    """The weld of the `side` arm's gripper holding `part`."""

    side: str
    part: str

    @property
    def name(self) -> str:
        """The weld name, grasp/<side>/<part>."""
        return f"grasp/{self.side}/{self.part}"


@dataclass(frozen=True)
class ConnectionWeld:
    """The weld of `part` connected to `target` at their mating sites."""

    part: str
    target: str

    @property
    def name(self) -> str:
        """The weld name, connect/<part>/<target>."""
        return f"connect/{self.part}/{self.target}"


class Welds:
    """Named grasp and connection welds of a station, switched in a context.

    Weld names are built by `grasp_name` and `connection_name` and read back by `parse`;
    nothing else spells or splits them."""

    def __init__(self, plant, welds: dict[str, Weld]):
        self._plant = plant
        self._welds = welds

    @staticmethod
    def grasp_name(side: str, part: str) -> str:
        """The weld name for the `side` gripper grasping `part`: "grasp/<side>/<part>"."""
        return GraspWeld(side, part).name

    @staticmethod
    def connection_name(part: str, target: str) -> str:
        """The weld name for `part` connected to `target`: "connect/<part>/<target>"."""
        return ConnectionWeld(part, target).name

    @staticmethod
    def parse(name: str) -> GraspWeld | ConnectionWeld:
        """The weld a name from `grasp_name` or `connection_name` denotes; a ModelError for
        anything else."""
        fields = name.split("/") if isinstance(name, str) else []
        if len(fields) == 3 and all(fields):
            kind, first, second = fields
            if kind == "grasp":
                return GraspWeld(first, second)
            if kind == "connect":
                return ConnectionWeld(first, second)
        raise ModelError(
            f"{name!r} is not a weld name (grasp/<side>/<part> or connect/<part>/<target>)"
        )

    def grasped(self, context) -> tuple[GraspWeld, ...]:
        """The active grasp welds in `context`, in declaration order."""
        welds = map(self.parse, self.active(context))
        return tuple(w for w in welds if isinstance(w, GraspWeld))

    @property
    def names(self) -> tuple[str, ...]:
        """Every declared weld name, in declaration order."""
        return tuple(self._welds)

    def _weld(self, name: str) -> Weld:
        try:
            return self._welds[name]
        except (KeyError, TypeError):
            raise ModelError(f"the station declares no weld named {name!r}") from None

    def set(self, context, name: str, active: bool) -> None:
        """Activate or deactivate one weld in the plant's context (or any parent context)."""
        if not isinstance(active, bool | np.bool_):
            raise ModelError(f"a weld is switched on or off by True or False, not {active!r}")
        weld = self._weld(name)
        self._plant.SetConstraintActiveStatus(_mine(self._plant, context), weld.id, bool(active))

    def is_active(self, context, name: str) -> bool:
        """Whether weld `name` is active in `context` (the plant's or any parent context)."""
        weld = self._weld(name)
        return self._plant.GetConstraintActiveStatus(_mine(self._plant, context), weld.id)

    def active(self, context) -> tuple[str, ...]:
        """The names of the welds active in `context`, in declaration order."""
        return tuple(n for n in self._welds if self.is_active(context, n))

    def grasp(self, context, side: str, part: str, active: bool = True) -> None:
        """Attach (or, with ``active=False``, release) `part` to the `side` gripper."""
        self.set(context, self.grasp_name(side, part), active)

    def connect(self, context, part: str, target: str, active: bool = True) -> None:
        """Weld (or, with ``active=False``, unweld) `part` to `target` at their mating sites."""
        self.set(context, self.connection_name(part, target), active)

    def deactivate_all(self, context) -> None:
        """Deactivate every weld: all parts free, nothing grasped."""
        for name in self._welds:
            self.set(context, name, False)


class Station(Diagram):
    """The station diagram, with handles on its plant, robot, furniture and welds."""

    def __init__(self, builder, plant, scene_graph, robot, robot_instance, parts, spec, welds):
        super().__init__()
        builder.BuildInto(self)
        self.plant = plant
        self.scene_graph = scene_graph
        self.robot: RobotDescription = robot
        self.robot_instance = robot_instance  # ModelInstanceIndex
        self.parts = parts  # part name -> ModelInstanceIndex
        self.spec: FurnitureSpec = spec
        self.welds: Welds = welds

    def CreateDefaultContext(self):
        """A default context with every weld inactive (Drake's default is active)."""
        context = super().CreateDefaultContext()
        self.welds.deactivate_all(context)
        return context

    def part_body(self, part: str):
        """The rigid body of `part` (each part is a single-body model instance)."""
        if part not in self.parts:
            raise ModelError(f"the station has no part {part!r}; it has {', '.join(self.parts)}")
        (index,) = self.plant.GetBodyIndices(self.parts[part])
        return self.plant.get_body(index)

    def frame(self, part: str, name: str):
        """A named frame (site or grasp) of a part."""
        if part not in self.parts:
            raise ModelError(f"the station has no part {part!r}; it has {', '.join(self.parts)}")
        if not isinstance(name, str) or not self.plant.HasFrameNamed(name, self.parts[part]):
            raise ModelError(f"part {part!r} has no frame {name!r}")
        return self.plant.GetFrameByName(name, self.parts[part])

    def gripper_frame(self, arm: str | None = None):
        """The gripper frame G of `arm` (None: the robot's first), where grasps are welded."""
        return self.plant.GetFrameByName(self.robot.arm(arm).gripper, self.robot_instance)

    def arm_joints(self, arm: str | None = None) -> list:
        """The joints of `arm` (None: the robot's first), base to tip."""
        return [
            self.plant.GetJointByName(n, self.robot_instance) for n in self.robot.arm(arm).joints
        ]


class StationDiagram(Diagram):
    """A diagram around a station (compose, assembly): its default context has every weld
    inactive too, as the station's own does."""

    def __init__(self, builder: DiagramBuilder, station: Station):
        super().__init__()
        builder.BuildInto(self)
        self.station = station

    def CreateDefaultContext(self):
        """A default context with every station weld inactive (Drake's default is active)."""
        context = super().CreateDefaultContext()
        self.station.welds.deactivate_all(context)
        return context


def build_station(scenario: Scenario | None = None, meshcat=None) -> Station:
    """Build the station of `scenario` (validated), with Meshcat visualisation when given."""
    check_meshcat(meshcat)
    scenario = (check_scenario(scenario, "build_station") or Scenario()).validate()
    spec = load_furniture(scenario.furniture, scenario.furniture_path)
    robot, workspace = scenario.robot_description(), scenario.workspace()
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = make_parser(plant)
    robot_instance = add_robot(plant, parser, robot)
    table_sdf = work_table_sdf(workspace.work_table_size, workspace.work_table_height)
    (table,) = parser.AddModelsFromString(table_sdf, "sdf")
    X_WT = RigidTransform([workspace.work_table_x, 0.0, workspace.work_table_height])
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("work_table", table), X_WT)
    parts = add_furniture(plant, parser, spec)
    _place_parts(plant, parts, spec, scenario)
    welds = _declare_welds(plant, robot, robot_instance, parts, spec)
    plant.Finalize()
    filter_robot_collisions(plant, scene_graph, robot_instance, robot)
    _export_ports(builder, plant, robot, robot_instance)
    if meshcat is not None:
        # 25 frames/s keeps a recording of a whole assembly near 10 MB.
        params = MeshcatVisualizerParams(
            role=Role.kIllustration, prefix="visual", publish_period=0.04
        )
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    station = Station(builder, plant, scene_graph, robot, robot_instance, parts, spec, welds)
    station.set_name(f"station_{spec.name}")
    return station


def check_scenario(scenario, where: str) -> Scenario | None:
    """`scenario` if it is a Scenario or None, else a ScenarioError saying what to pass."""
    if scenario is None or isinstance(scenario, Scenario):
        return scenario
    hint = (
        f"load_scenario(furniture={scenario!r})" if isinstance(scenario, str) else "load_scenario()"
    )
    raise ScenarioError(f"{where} takes a Scenario, not {scenario!r}: pass one, e.g. {hint}")


PLACEMENT_RESTARTS = 20  # whole draws before a placement is given up
PLACEMENT_DRAWS = 200_000  # draws of one part's pose, at most, over every restart
"""The total work a placement may take: 20 restarts of 5 parts at the default 2000 tries
each, so no placement the defaults allow changes, and a huge `max_tries` cannot hang."""


def _pair(value) -> tuple[float, float] | None:
    """`value` as two finite floats, or None when it is not a pair of finite numbers."""
    if isinstance(value, str | bytes):
        return None
    try:
        a, b = value
    except (TypeError, ValueError):
        return None
    return (float(a), float(b)) if is_finite(a) and is_finite(b) else None


def _check_placement(spec: FurnitureSpec, scenario: Scenario, w, half_table: np.ndarray) -> None:
    """Raise ScenarioError when the placement bounds are malformed (not finite [low, high],
    a bad reach disc, clearance or budget) or plainly impossible: the free parts' region
    misses the reach disc, a part is wider than the table, or the footprints with their
    clearance cover more area than the table (the discs of radius r + clearance / 2 are
    disjoint and lie on the table grown by clearance / 2)."""
    p = w.placement
    for name in ("x", "y", "yaw", "jig_x", "jig_y", "jig_yaw"):
        lo_hi = _pair(getattr(p, name))
        if lo_hi is None or not lo_hi[0] <= lo_hi[1]:
            raise ScenarioError(
                f"placement.{name} must be finite [low, high], not {getattr(p, name)!r}"
            )
    c = _pair(p.reach_center)
    if c is None:
        raise ScenarioError(
            f"placement.reach_center must be finite [x, y] [m], not {p.reach_center!r}"
        )
    if not (is_finite(p.reach_radius) and p.reach_radius > 0):
        raise ScenarioError(f"placement.reach_radius must be positive, not {p.reach_radius!r}")
    if not (is_finite(p.clearance) and p.clearance >= 0):
        raise ScenarioError(f"placement.clearance must be >= 0 m, not {p.clearance!r}")
    tries = p.max_tries
    if isinstance(tries, bool) or not isinstance(tries, numbers.Integral) or tries < 1:
        raise ScenarioError(f"placement.max_tries must be a positive integer, not {tries!r}")
    for name in ("work_table_x", "work_table_height"):
        if not is_finite(getattr(w, name)):
            raise ScenarioError(f"{name} must be a finite number, not {getattr(w, name)!r}")
    if half_table.shape != (2,) or not (np.isfinite(half_table).all() and (half_table > 0).all()):
        raise ScenarioError(f"the table's half extents must be positive, not {half_table.tolist()}")
    seed = scenario.seed
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ScenarioError(f"the seed must be a non-negative integer, not {seed!r}")
    nearest = np.clip(c, [p.x[0], p.y[0]], [p.x[1], p.y[1]])  # of the free parts' region
    if spec.free_parts and np.linalg.norm(nearest - np.asarray(c)) > p.reach_radius:
        raise ScenarioError(
            "placement.x and placement.y lie outside the reach disc; no free part can be placed"
        )
    widest = max(part.footprint_radius for part in spec.parts)
    grown = 2 * half_table + p.clearance  # [m] the table grown by clearance / 2 a side
    area = sum(math.pi * (part.footprint_radius + p.clearance / 2) ** 2 for part in spec.parts)
    if widest > half_table.min() or area > grown[0] * grown[1]:
        raise ScenarioError(
            f"the parts of {spec.name!r} cannot fit on the work table with a clearance of "
            f"{p.clearance:g} m; lower the clearance"
        )


def sample_placement(
    spec: FurnitureSpec,
    scenario: Scenario,
    anchors: dict[str, np.ndarray] | None = None,
    table_half_extents=None,
) -> dict[str, RigidTransform]:
    """Seeded, collision-free planar poses X_WP of every part on the work table.

    Each part's anchor, a point [m] in its frame (the grasp point of a free part, so that
    the gripper can reach it; the origin of a jig), is drawn uniformly in the placement
    bounds (the jig bounds for a jig) and, for a free part, in the reach disc; its yaw is
    uniform in its range. A sample is rejected when its footprint circle
    leaves the work table or comes within `clearance` of one already placed. Parts rest with
    their part frame `rest_height` above the table surface. Interchangeable parts
    (`FurnitureSpec.interchangeable`) are then labelled by distance to the first jig. The
    work table and the bounds are the scenario's workspace (`Scenario.workspace`);
    `table_half_extents` [m] overrides the table's.
    """
    if not isinstance(scenario, Scenario):
        check_scenario(scenario, "a placement")
    w = scenario.workspace()
    if table_half_extents is None:
        table_half_extents = [v / 2 for v in w.work_table_size]
    try:
        half_table = np.asarray(table_half_extents, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"bad table half extents {table_half_extents!r}") from None
    _check_placement(spec, scenario, w, half_table)
    rng = np.random.default_rng(scenario.seed)
    p = w.placement
    anchors = anchors or {}
    budget = PLACEMENT_DRAWS
    for _ in range(PLACEMENT_RESTARTS):  # a crowded draw starts over, from the same stream
        poses, draws = _place_all(spec, w, rng, anchors, half_table, budget)
        budget -= draws
        if poses is not None:
            break
        if budget <= 0:
            raise ScenarioError(
                f"cannot place the parts of {spec.name!r} without overlap in "
                f"{PLACEMENT_DRAWS} draws; widen the placement bounds or lower the clearance"
            )
    else:
        raise ScenarioError(
            f"cannot place the parts of {spec.name!r} without overlap in {PLACEMENT_RESTARTS} "
            f"draws of {p.max_tries} tries per part; widen the placement bounds"
        )
    if spec.fixed_parts:  # identical parts take the sampled poses nearest the jig first
        jig = poses[spec.fixed_parts[0].name].translation()[:2]
        for group in spec.interchangeable:
            by_distance = sorted(
                (poses[n] for n in group), key=lambda X: np.linalg.norm(X.translation()[:2] - jig)
            )
            poses.update(zip(group, by_distance, strict=True))
    return poses


def _place_all(spec, w, rng, anchors, half_table, budget: int):
    """One draw of every part's pose (see `sample_placement`) in workspace `w`, in at most
    `budget` draws of a part's pose: (the poses, or None if one does not fit; the draws)."""
    p = w.placement
    draws = 0
    table_xy = np.array([w.work_table_x, 0.0])
    placed: list[tuple[np.ndarray, float]] = []
    poses = {}
    for part in spec.parts:
        r = part.footprint_radius
        anchor = np.asarray(anchors.get(part.name, np.zeros(2)))[:2]
        x, y, yaw_range = (p.jig_x, p.jig_y, p.jig_yaw) if part.fixed else (p.x, p.y, p.yaw)
        for _ in range(min(p.max_tries, budget - draws)):
            draws += 1
            yaw = rng.uniform(*yaw_range)
            c, s = np.cos(yaw), np.sin(yaw)
            anchor_W = np.array([rng.uniform(*x), rng.uniform(*y)])
            if not part.fixed and np.linalg.norm(anchor_W - p.reach_center) > p.reach_radius:
                continue
            xy = anchor_W - np.array([[c, -s], [s, c]]) @ anchor
            on_table = np.all(np.abs(xy - table_xy) + r <= half_table)
            if on_table and all(
                np.linalg.norm(xy - xy_b) >= r + r_b + p.clearance for xy_b, r_b in placed
            ):
                break
        else:
            return None, draws
        placed.append((xy, r))
        z = w.work_table_height + part.rest_height
        poses[part.name] = RigidTransform(RollPitchYaw(0, 0, yaw), [xy[0], xy[1], z])
    return poses, draws


def grasp_anchors(plant, parts, spec: FurnitureSpec) -> dict[str, np.ndarray]:
    """The grasp point [m] of each free part in its part frame (before or after Finalize)."""
    return {
        part.name: plant.GetFrameByName("grasp", parts[part.name])
        .GetFixedPoseInBodyFrame()
        .translation()
        for part in spec.free_parts
    }


def _place_parts(plant, parts, spec: FurnitureSpec, scenario: Scenario) -> None:
    """Weld jig parts to the world; give free parts their default pose."""
    anchors = grasp_anchors(plant, parts, spec)
    for name, X_WP in sample_placement(spec, scenario, anchors).items():
        (index,) = plant.GetBodyIndices(parts[name])
        body = plant.get_body(index)
        if spec.part(name).fixed:
            plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WP)
        else:
            plant.SetDefaultFloatingBaseBodyPose(body, X_WP)


def _declare_welds(plant, robot, robot_instance, parts, spec: FurnitureSpec) -> Welds:
    """One weld per (arm's gripper, free part) grasp and one per connection, at canonical
    offsets."""

    def body_and_pose(frame):
        return frame.body(), frame.GetFixedPoseInBodyFrame()

    welds = {}
    for arm in robot.arms:
        gripper = _pose_on_moving_body(plant, plant.GetFrameByName(arm.gripper, robot_instance))
        for part in spec.free_parts:
            grasp = plant.GetFrameByName("grasp", parts[part.name])
            name = Welds.grasp_name(arm.name, part.name)
            welds[name] = Weld(name, plant.AddWeldConstraint(*gripper, *body_and_pose(grasp)))
    for c in spec.connections:
        target = plant.GetFrameByName(c.target_site, parts[c.target])
        site = plant.GetFrameByName(c.part_site, parts[c.part])
        name = Welds.connection_name(c.part, c.target)
        welds[name] = Weld(
            name, plant.AddWeldConstraint(*body_and_pose(target), *body_and_pose(site))
        )
    return Welds(plant, welds)


def _pose_on_moving_body(plant, frame):
    """(body, X_BF): `frame` expressed on the nearest body up its chain of weld joints.

    SAP sizes a weld constraint's near-rigid stiffness from the bodies' masses; on a light
    tool-frame body (Baxter's 0.1 g gripper link) it sags by millimetres under a part, on the
    wrist it does not.
    """
    from pydrake.multibody.tree import WeldJoint

    body, X_BF = frame.body(), frame.GetFixedPoseInBodyFrame()
    inboard = {
        plant.get_joint(j).child_body().index(): plant.get_joint(j) for j in plant.GetJointIndices()
    }
    while (joint := inboard.get(body.index())) is not None and isinstance(joint, WeldJoint):
        X_PJ = joint.frame_on_parent().GetFixedPoseInBodyFrame()
        X_CJ = joint.frame_on_child().GetFixedPoseInBodyFrame()
        X_BF = X_PJ.multiply(joint.X_FM()).multiply(X_CJ.inverse()).multiply(X_BF)
        body = joint.parent_body()
    return body, X_BF


def _export_ports(builder: DiagramBuilder, plant, robot, robot_instance) -> None:
    """Map the per-arm ports onto the plant's desired-state and state vectors."""
    actuated = [
        plant.get_joint_actuator(i).joint() for i in plant.GetJointActuatorIndices(robot_instance)
    ]
    n_act = len(actuated)
    arms = robot.arms
    sizes = [2 * a.num_joints for a in arms]
    # Multiplexed input u = [each arm's q, v; then each arm's finger opening].
    mux = builder.AddSystem(Multiplexer(sizes + [1] * len(arms)))
    starts = np.cumsum([0] + sizes)
    D = np.zeros((2 * n_act, int(starts[-1]) + len(arms)))
    for k, joint in enumerate(actuated):
        for s, arm in enumerate(arms):
            if joint.name() in arm.joints:
                j = arm.joints.index(joint.name())
                D[k, starts[s] + j] = 1.0  # q_d
                D[n_act + k, starts[s] + arm.num_joints + j] = 1.0  # v_d
            f = arm.fingers
            for finger, sign in zip(f.joints, f.signs, strict=True):
                if joint.name() == finger:
                    D[k, starts[-1] + s] = sign  # the opening -> each finger's travel
    gain = builder.AddSystem(MatrixGain(D))
    builder.Connect(mux.get_output_port(), gain.get_input_port())
    builder.Connect(gain.get_output_port(), plant.get_desired_state_input_port(robot_instance))
    for s, arm in enumerate(arms):
        side = arm.name
        builder.ExportInput(mux.get_input_port(s), f"{side}_arm_desired_state")
        builder.ExportInput(mux.get_input_port(len(arms) + s), f"{side}_gripper_position")
        joints = [plant.GetJointByName(n, robot_instance).index() for n in arm.joints]
        selector = builder.AddSystem(MatrixGain(plant.MakeStateSelectorMatrix(joints)))
        selector.set_name(f"{side}_arm_state_selector")
        builder.Connect(plant.get_state_output_port(), selector.get_input_port())
        builder.ExportOutput(selector.get_output_port(), f"{side}_arm_state")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(_scene_graph_query_port(builder, plant), "query_object")


def _scene_graph_query_port(builder, plant):
    for system in builder.GetSystems():
        if system.get_name() == "scene_graph":
            return system.get_query_output_port()
    raise ModelError("the station has no scene graph")


def _station_context(station, context, where: str):
    """Check that `context` is `station`'s own (a Station and its context), or raise."""
    if not isinstance(station, Station):
        raise ModelError(f"{where} takes a Station (build_station(...)), not {station!r}")
    _context(context, f"{where}'s context")
    try:
        station.ValidateContext(context)
    except RuntimeError:
        raise ModelError(
            f"{where} needs the station's own context (station.CreateDefaultContext(), or "
            "station.GetMyContextFromRoot(root) inside a diagram)"
        ) from None


def hold_inputs(station: Station, context, q: dict | None = None, opening: float | None = None):
    """Fix every station input so that each arm holds a pose and each gripper an opening.

    q: arm name -> its finite joint angles [rad], within its limits (an arm left out holds
    its neutral pose); opening [m] within every gripper's [closed, open] (None: open).
    Anything else is a typed error (Drake would abort)."""
    _station_context(station, context, "hold_inputs")
    q = {} if q is None else q
    if not isinstance(q, dict) or set(q) - set(station.robot.arm_names):
        raise ControllerError(
            f"q maps arm names ({', '.join(station.robot.arm_names)}) to angles, not {q!r}"
        )
    held = []
    for arm in station.robot.arms:
        f = arm.fingers
        width = f.open if opening is None else opening
        if not (is_finite(width) and f.closed <= width <= f.open):
            raise ControllerError(
                f"the {arm.name} gripper's opening must be in [{f.closed}, {f.open}] m, "
                f"not {width!r}"
            )
        angles = q.get(arm.name)
        n = arm.num_joints
        try:
            angles = np.array(arm.neutral if angles is None else angles, dtype=float)
        except (TypeError, ValueError):
            raise ControllerError(
                f"the {arm.name} arm's pose must be {n} joint angles [rad], not {angles!r}"
            ) from None
        if angles.shape != (n,) or not np.isfinite(angles).all():
            raise ControllerError(
                f"the {arm.name} arm's pose must be {n} finite joint angles [rad], "
                f"not {angles.tolist()}"
            )
        joints = station.arm_joints(arm.name)
        lo = np.array([j.position_lower_limit() for j in joints]) - LIMIT_SLACK
        hi = np.array([j.position_upper_limit() for j in joints]) + LIMIT_SLACK
        if not np.all((lo <= angles) & (angles <= hi)):
            raise ControllerError(
                f"the {arm.name} arm's pose must be within its joint limits, not {angles.tolist()}"
            )
        held.append((arm.name, angles, float(width)))
    for name, angles, width in held:
        station.GetInputPort(f"{name}_arm_desired_state").FixValue(
            context, np.r_[angles, 0 * angles]
        )
        station.GetInputPort(f"{name}_gripper_position").FixValue(context, [width])


def arm_positions(station: Station, context, arm: str | None = None) -> np.ndarray:
    """Measured joint angles [rad] of `arm` (None: the robot's first), base to tip."""
    _station_context(station, context, "arm_positions")
    n = station.robot.arm(arm).num_joints
    return (
        station.GetOutputPort(f"{station.robot.arm(arm).name}_arm_state").Eval(context)[:n].copy()
    )


def station_report(station: Station, context) -> dict:
    """Bodies, site and grasp frames and world poses of the parts, as plain JSON data."""
    _station_context(station, context, "station_report")
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)

    def pose(X: RigidTransform) -> dict:
        return {
            "xyz": X.translation().tolist(),
            "rpy": RollPitchYaw(X.rotation()).vector().tolist(),
        }

    parts = {}
    for name, model in station.parts.items():
        body = station.part_body(name)
        frames = {
            f.name(): pose(f.CalcPoseInWorld(plant_context))
            for f in (plant.get_frame(i) for i in plant.GetFrameIndices(model))
            if f.name() == "grasp" or "conn_site" in f.name()
        }
        parts[name] = {
            "body": body.name(),
            "fixed": station.spec.part(name).fixed,
            "mass_kg": body.default_mass(),
            "pose": pose(body.EvalPoseInWorld(plant_context)),
            "frames": frames,
        }
    return {
        "furniture": station.spec.name,
        "robot": station.robot.name,
        "bodies": [plant.get_body(BodyIndex(i)).name() for i in range(plant.num_bodies())],
        "parts": parts,
        "welds": list(station.welds.names),
    }


def run_station(
    scenario: Scenario, duration: float = 2.0, record=None, meshcat=None, realtime_rate=None
) -> dict:
    """Build the station, hold every arm still for `duration` [s], optionally record it.

    `meshcat`: a pydrake Meshcat (e.g. `StartMeshcat()`) to show the run in live, or None;
    `realtime_rate`: the Simulator's target realtime rate (None: 1.0 with a Meshcat, else
    as fast as possible; see `ccb.diagrams.recording.check_live`)."""
    import time

    from pydrake.systems.analysis import Simulator

    from ccb.diagrams.recording import check_live, start_viewing, viewer, write_recording

    scenario = check_scenario(scenario, "run_station") or Scenario()
    if not (is_finite(duration) and duration > 0):
        raise ScenarioError(f"the duration must be positive, not {duration!r}")
    if record is not None and not isinstance(record, str | os.PathLike):
        raise ScenarioError(f"a recording is written to a path, not {record!r}")
    realtime_rate = check_live(meshcat, realtime_rate)
    check_outputs({"the recording": record}, ScenarioError)
    drawn_in = viewer(meshcat, record)
    started = time.perf_counter()
    station = build_station(scenario, drawn_in)
    build_s = time.perf_counter() - started
    context = station.CreateDefaultContext()
    hold_inputs(station, context)
    simulator = Simulator(station, context)
    visualizer = start_viewing(
        simulator, station, live=meshcat is not None, record=record, realtime_rate=realtime_rate
    )
    simulator.Initialize()
    started = time.perf_counter()
    simulator.AdvanceTo(duration)
    sim_wall_s = time.perf_counter() - started
    dt = scenario.plant_config.time_step
    report = station_report(station, context)
    q = {arm.name: arm_positions(station, context, arm.name) for arm in station.robot.arms}
    report.update(
        scenario={"seed": scenario.seed, "time_step": dt},
        build_s=build_s,
        duration_s=duration,
        sim_wall_s=sim_wall_s,
        step_us=1e6 * sim_wall_s / max(1, round(duration / dt)),
        arm_hold_error_rad=max(
            float(np.abs(q[a.name] - a.neutral).max()) for a in station.robot.arms
        ),
    )
    if record:
        report["recording"] = str(record)
        report["recording_bytes"] = write_recording(drawn_in, visualizer, record)
    return report
