"""Walkouts: one composition run from a random start s to a random goal s' (Eq. 1).

A walkout samples, from its own seed (``ccb.estimates.walkout_seed``):

- the goal s': an arm configuration q' uniform within the URDF limits and collision-free;
  the goal of each frame controller is the pose the held part's site takes at q', and the
  screw goal is the wrist angle of q'. Every goal is reachable by construction, and all the
  controllers' goals agree;
- the start s: a configuration q uniform within the limits, collision-free with the target
  part placed at the goal (its site on the held part's site at q').

It runs the composition for at most T updates, stopping early on *met* or *bad progress*.

Contact: the start and goal are rejected when the robot collides with itself, the held part
or the target (only pairs that touch in every pose are filtered, as in the station). While a
walkout runs, contact is simulated between the objects (held part and target) and between
the robot and the target, but not within the robot nor between the robot and the part it
holds. Reactive potential-field controllers have no self-collision avoidance, and the
connect actions these estimates serve run near their target, where self-contact does not
arise; with it, uniform random walkouts mostly measure Baxter's self-collision cylinders
(the README's walkout notes give the figures). The paper attributes its failures to joint
limits and collisions between objects.

Clutter: with ``WalkoutConfig.obstacles`` = K, K boxes are placed across the held part's
path from its start to its goal, clear of both (`ccb.diagrams.obstacles`), and each result
counts the update instants, after the first, at which the arm or the held part touched one
(`collisions`; kinematic walkouts pass through them and count the same instants). A
controller that reads signed distances (`clearance`) gets them against the target and the
obstacles, from a `WitnessSystem` in the walkout diagram, or from the sampler's plant in
kinematic walkouts.

Fidelity:

- ``dynamic``: a walkout plant reduced to what a walkout needs: the robot with only the
  active arm's joints (every other joint frozen at the neutral pose, fingers open), the held
  part welded to the gripper by a joint at its grasp, the target part welded at the goal
  (an immovable obstacle, placed per walkout by a frame parameter), point contact, SAP
  (TAMSI ignores PD gains, and Drake deprecates it), PD on the arm as in the station. The
  robot's gravity is as in the station. The plant a composition drives is the arm alone
  (`add_arm_chain`: for Baxter 21 moving bodies instead of 57; the same mass matrix, and
  every geometry that can meet another), with no visual geometry and unsampled output
  ports (only the state is read), all of which make a step cheaper (`ccb bench` measures
  it). The sampler keeps the whole robot, its other joints frozen.

  Time step: dt = 0.05 s, one plant step per 50 ms controller update (the period must be a
  multiple of dt). The composition looks one plant step ahead and its command acts at the
  update instant (`NullspaceComposition`'s timing note), so the arm is pulled to each
  command's end point within the step; SAP's PD and contact are implicit, hence stable at
  this step. The long step is optimistic, so estimates that must predict execution (the
  shipped ready tables) are made at the station's step; `ccb bench`'s `fidelity` compares
  the two steps from the same starts, `ccb fidelity` compares Drake's contact options and
  finer steps (`ccb.diagrams.fidelity`), `tests/test_fidelity.py` bounds the difference,
  and the README's note under Tables I and II gives the figures.
- ``kinematic``: the same controllers and composer, the command integrated on the arm's
  kinematics with perfect tracking and no dynamics or contact.

Both run a composition update as one compiled call (`CompiledComposition`, and its
`CompiledUpdate` in the kinematic loop) when every controller has a compiled task, as the
built-in ones do; a user's Python controller runs through `ControllerSystem`s (the same
commands, bit for bit, at several times the cost).

A `WalkoutWorker` builds its diagrams once and reuses one Simulator and context per
composition across walkouts: it resets time and state, fixes the goals, calls
`Initialize()`, and the composition ends the run at the update that finishes it (met, bad
progress or T updates; `end_after`), without a monitor to call every step.
"""

from __future__ import annotations

import math
import numbers
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    ProximityProperties,
    Role,
    RoleAssign,
)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import FixedOffsetFrame
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus

from ccb.checks import is_finite, is_real
from ccb.composer import CompiledUpdate, Composer, Progress
from ccb.composition import Chain, Composition, parse_entry
from ccb.controllers import (
    Controller,
    FrameGoal,
    GoalRequest,
    TaskStepError,
    _array,
    controllers_from_basis,
    goals_for,
)
from ccb.errors import CcbError, ControllerError, ModelError
from ccb.estimates import FIDELITIES, PAIRED, RECOVERY, STARTS, WalkoutResult, walkout_seed
from ccb.estimators import DEFAULT_READY_NOISE, non_negative_int
from ccb.models.furniture import (
    FurnitureSpec,
    load_furniture,
    make_parser,
    part_sdf,
    site_in_gripper,
)
from ccb.models.robot import DEFAULT_ROBOT, RobotDescription, load_robot
from ccb.models.robot_plant import (
    add_arm_chain,
    add_robot,
    filter_robot_collisions,
    others_frozen,
)
from ccb.settings import (
    MAX_OBSTACLES,
    MAX_STEPS_PER_UPDATE,
    ComposerSettings,
    WalkoutPlant,
    WalkoutSettings,
)
from ccb.stats import Outcome
from ccb.systems.composition import add_composition
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics

from . import obstacles as clutter

TARGET_ANCHOR = "target_anchor"  # the world frame the target is welded to
READY_TRIES = 3  # ready starts drawn near one goal before another goal is drawn

WALKOUT_FAULTS = (CcbError, RuntimeError, FloatingPointError, OverflowError, np.linalg.LinAlgError)
"""What a walkout records as outcome ``failed`` rather than raising: ccb's own faults (no
collision-free sample, a goal out of reach, a composition the action does not allow),
Drake's (a RuntimeError: a solver that did not converge, a non-finite pose in the scene
graph) and floating-point faults. Anything else a walkout raises (ZeroDivisionError,
TypeError, AttributeError, KeyError, IndexError, AssertionError, ...) is a bug, and the run
fails with it; so is a controller's step that returns no TaskStep of the arm's shape
(`TaskStepError`, a ControllerError that is a bug)."""


def is_walkout_fault(error: BaseException) -> bool:
    """Whether `error` is a fault a walkout records as ``failed`` (`WALKOUT_FAULTS`) rather
    than a bug that ends the run (NotImplementedError and RecursionError are RuntimeErrors
    that are bugs, and TaskStepError is a ControllerError that is one)."""
    return isinstance(error, WALKOUT_FAULTS) and not isinstance(
        error, NotImplementedError | RecursionError | TaskStepError
    )


def _plain(value):
    """A numpy integer or real as Python's int or float; anything else unchanged. A
    narrower float is read as its shortest decimal (np.float32(0.05) is 0.05, as typed)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, np.floating) and not isinstance(value, float):
        return float(np.format_float_positional(value, unique=True))
    return value


@dataclass(frozen=True)
class WalkoutConfig:
    """Everything a walkout worker is built from (picklable, so workers can rebuild it).

    `furniture` is the piece's spec, which a worker builds from without reading a file; a
    name given instead is loaded from the shipped pieces and ``CCB_FURNITURE_PATH``. `robot`
    likewise is a description (a name or a YAML path is loaded, `load_robot`), and `arm` one
    of its arms ("" is its first); the arm's gains are the description's."""

    furniture: FurnitureSpec | str = "swivel_chair"
    action: str = "insert"
    part: str = ""  # the held part; "" = the first part `action` connects (column, leg0)
    fidelity: str = "dynamic"
    steps: int = 300  # T: controller updates at most
    time_step: float = WalkoutSettings.time_step  # [s] the plant step (`WalkoutSettings`)
    settings: ComposerSettings = field(default_factory=ComposerSettings)
    robot: RobotDescription | str = DEFAULT_ROBOT
    arm: str = ""
    sample_tries: int = WalkoutSettings.sample_tries  # per collision-free configuration
    starts: str = "uniform"  # the start distribution: "uniform" (the paper's) or "ready"
    ready_distance: tuple[float, float] = tuple(WalkoutSettings().ready_distance)  # [m]
    ready_noise: float = DEFAULT_READY_NOISE  # [rad] ready starts: each joint off by U[-n, n]
    plant: WalkoutPlant = field(default_factory=WalkoutPlant)  # contact; studies only
    obstacles: int = 0  # K boxes placed near the held part's path (`ccb.diagrams.obstacles`)

    def __post_init__(self) -> None:
        """Store numpy numbers as Python's and a sequence `ready_distance` as a tuple, so the
        config stays hashable and picklable (`validate` checks the values); a furniture name
        becomes its spec."""
        if isinstance(self.furniture, str):
            object.__setattr__(self, "furniture", load_furniture(self.furniture))
        if isinstance(self.robot, str):
            object.__setattr__(self, "robot", load_robot(self.robot))
        if isinstance(self.robot, RobotDescription) and self.arm == "":
            object.__setattr__(self, "arm", self.robot.arms[0].name)
        for f in ("steps", "sample_tries", "time_step", "ready_noise"):
            object.__setattr__(self, f, _plain(getattr(self, f)))
        d = self.ready_distance
        if isinstance(d, list | tuple | np.ndarray) and np.ndim(d) == 1:
            object.__setattr__(self, "ready_distance", tuple(_plain(v) for v in d))

    @property
    def robot_arm(self) -> str:
        """The arm the walkouts run on as "<robot>/<arm>", as estimate tables record it."""
        return f"{self.robot.name}/{self.arm}"

    @classmethod
    def from_scenario(cls, scenario, furniture: FurnitureSpec, action: str, **fields):
        """The config of walkouts that run as `scenario` executes: its composer settings,
        robot and arm, and its walkout settings; `fields` set the others (part, fidelity,
        steps, starts, ready_noise) or override these."""
        w = scenario.walkout
        base = dict(
            settings=scenario.composer, robot=scenario.robot_description(),
            arm=scenario.arm_description().name, time_step=w.time_step,
            sample_tries=w.sample_tries, ready_distance=tuple(w.ready_distance),
        )  # fmt: skip
        return cls(furniture=furniture, action=action, **{**base, **fields})

    def validate(self) -> WalkoutConfig:
        """This config, or a ControllerError naming the first bad field."""
        if not isinstance(self.furniture, FurnitureSpec):
            raise ControllerError(
                f"the walkout furniture must be a FurnitureSpec or a name, not {self.furniture!r}"
            )
        for name in ("action", "part"):
            if not isinstance(value := getattr(self, name), str):
                raise ControllerError(f"the walkout {name} must be a name, not {value!r}")
        if self.fidelity not in FIDELITIES:
            raise ControllerError(
                f"unknown fidelity {self.fidelity!r}; choose dynamic or kinematic"
            )
        for name in ("steps", "sample_tries"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ControllerError(f"{name} must be a positive integer, not {value!r}")
        if not (is_finite(self.time_step) and self.time_step > 0):
            raise ControllerError(f"the time step must be positive, not {self.time_step!r}")
        k = self.obstacles
        if (
            isinstance(k, bool)
            or not isinstance(k, numbers.Integral)
            or not 0 <= k <= MAX_OBSTACLES
        ):
            raise ControllerError(
                f"obstacles must be an integer in [0, {MAX_OBSTACLES}], not {k!r}"
            )
        if not isinstance(self.plant, WalkoutPlant):
            raise ControllerError(f"plant must be a WalkoutPlant, not {self.plant!r}")
        if not isinstance(self.settings, ComposerSettings):
            raise ControllerError(f"settings must be ComposerSettings, not {self.settings!r}")
        if not isinstance(self.robot, RobotDescription):
            raise ControllerError(f"the walkout robot must be a description, not {self.robot!r}")
        try:
            self.robot.validate().arm(self.arm)
        except ModelError as e:
            raise ControllerError(str(e)) from None
        per_update = self.settings.period / self.time_step
        if self.fidelity == "dynamic" and not 1 <= round(per_update) <= MAX_STEPS_PER_UPDATE:
            raise ControllerError(
                f"the time step {self.time_step!r} s must give 1 to {MAX_STEPS_PER_UPDATE} plant "
                f"steps per controller period of {self.settings.period!r} s"
            )
        if self.fidelity == "dynamic" and abs(per_update - round(per_update)) > 1e-9 * per_update:
            raise ControllerError(
                f"the time step {self.time_step!r} s must divide the controller period "
                f"{self.settings.period!r} s"
            )
        if not (is_finite(self.ready_noise) and 0 <= self.ready_noise <= math.pi):
            raise ControllerError(
                f"the ready noise must be in [0, π] rad (beyond, a joint only wraps), not "
                f"{self.ready_noise!r}"
            )
        d = self.ready_distance
        if not (
            isinstance(d, tuple | list)
            and len(d) == 2
            and all(map(is_finite, d))
            and 0 <= d[0] <= d[1]
        ):
            raise ControllerError(f"the ready distance must be [low, high] >= 0 m, not {d!r}")
        if self.starts not in STARTS:
            raise ControllerError(
                f"unknown start distribution {self.starts!r}; choose uniform or ready"
            )
        return self


@dataclass(frozen=True)
class ConnectTask:
    """What an action instance drives: `part_site` of the held `part` onto `target_site`."""

    action: str
    part: str
    target: str
    part_site: str
    target_site: str
    angles: tuple[float, ...]  # [deg] allowed rotations about the site z axis; () = any


def connect_task(spec, action: str, part: str | None = None) -> ConnectTask:
    """The connection of furniture `spec` that `action` makes with `part` (default: the
    first of its connections by `action`)."""
    for c in spec.connections:
        if c.action == action and (part is None or c.part == part):
            return ConnectTask(action, c.part, c.target, c.part_site, c.target_site, c.angles)
    raise ControllerError(
        f"furniture {spec.name!r} has no {action!r} connection" + (f" for {part!r}" if part else "")
    )


def _build_plant(builder, config: WalkoutConfig, task: ConnectTask, run: bool = False, X_WT=None):
    """The reduced walkout plant (finalized): one arm, the held part, the target obstacle.

    `run` builds the plant a composition drives: the static links folded into the base, no
    visual geometry, unsampled output ports (nothing reads the contact results or reaction
    forces that sampling would compute every step). The sampler's plant keeps every link,
    so its collision filters (adjacent bodies) are the station's. `X_WT` is the target's
    default pose (a context resets to it)."""
    options = config.plant
    plant_config = MultibodyPlantConfig(
        time_step=config.time_step, discrete_contact_approximation=options.approximation,
        contact_model=options.contact_model,
        sap_near_rigid_threshold=options.near_rigid_threshold, use_sampled_output_ports=not run,
    )  # fmt: skip
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    robot, arm_description = config.robot, config.robot.arm(config.arm)
    if run:
        arm = add_arm_chain(plant, robot, arm_description)
    else:
        arm = add_robot(plant, Parser(plant), robot, others_frozen(robot, arm_description))
    spec = config.furniture
    parser = make_parser(plant)
    (part,) = parser.AddModelsFromString(part_sdf(spec, task.part), "sdf")
    (target,) = parser.AddModelsFromString(part_sdf(spec, task.target), "sdf")
    # The held part rides on the gripper: a weld joint at its grasp, no constraint needed.
    gripper = plant.GetFrameByName(arm_description.gripper, arm)
    plant.WeldFrames(gripper, plant.GetFrameByName("grasp", part))
    # The target is an immovable obstacle at the goal (a free one was pushed away, up to
    # 0.24 m, by the parts it should stop): welded to a world frame whose pose is a context
    # parameter, set per walkout (`set_target_pose`).
    anchor = FixedOffsetFrame(TARGET_ANCHOR, plant.world_frame(), X_WT or RigidTransform())
    anchor = plant.AddFrame(anchor)
    plant.WeldFrames(anchor, plant.GetBodyByName(task.target, target).body_frame())
    clutter.add_obstacles(plant, parser, config.obstacles)
    plant.Finalize()
    _replace_contact_properties(plant, scene_graph, options)
    if not run:  # sampled starts and goals must clear even the torso's convex hull
        filter_robot_collisions(plant, scene_graph, arm, robot, body=False)
    part_body = plant.GetBodyByName(task.part, part)
    target_body = plant.GetBodyByName(task.target, target)
    return plant, scene_graph, (arm, part_body, target_body)


def _replace_contact_properties(plant, scene_graph, options: WalkoutPlant) -> None:
    """Give every proximity geometry the contact properties `options` sets (none for the
    default plant): the models' own are kept but for those."""
    replaced = options.properties()
    if options.friction is not None:
        mu = options.friction
        replaced[("material", "coulomb_friction")] = CoulombFriction(mu, mu)
    if not replaced:
        return
    inspector = scene_graph.model_inspector()
    for g in inspector.GetAllGeometryIds(Role.kProximity):
        props = ProximityProperties(inspector.GetProximityProperties(g))
        for (group, name), value in replaced.items():
            if props.HasProperty(group, name):
                props.UpdateProperty(group, name, value)
            else:
                props.AddProperty(group, name, value)
        scene_graph.AssignRole(plant.get_source_id(), g, props, RoleAssign.kReplace)


class WalkoutDiagram(Diagram):
    """The walkout plant, with one composition driving the arm when one is given.

    `kinematics` (an `ArmKinematics`, default: a new one) may be shared by the diagrams of
    one process, which run one at a time; it saves building a control plant per diagram.
    `X_WT` is the target's default pose (default: identity; `set_target_pose` moves it)."""

    def __init__(
        self,
        config: WalkoutConfig,
        task: ConnectTask,
        composition=None,
        controllers=None,
        kinematics: ArmKinematics | None = None,
        X_WT: RigidTransform | None = None,
    ):
        super().__init__()
        builder = DiagramBuilder()
        self.plant, self.scene_graph, (self.arm, self.part_body, self.target_body) = _build_plant(
            builder, config, task, composition is not None, X_WT
        )
        self.obstacle_bodies = tuple(
            self.plant.GetBodyByName(clutter.name(k)) for k in range(config.obstacles)
        )
        self.obstacle_geometries = frozenset(
            g for b in self.obstacle_bodies for g in self.plant.GetCollisionGeometriesForBody(b)
        )
        self.composer = None
        self.controllers: dict[str, ControllerSystem] = {}  # empty when compiled
        self.goal_names = () if composition is None else composition.priority
        if composition is not None:
            kin = kinematics or ArmKinematics(config.robot, config.arm)
            arm_state = self.plant.get_state_output_port(self.arm)
            # Compiled when every controller is a built-in kind; a user's Python controller
            # runs through ControllerSystems feeding the composition.
            added = add_composition(
                builder, composition, controllers, kin, arm_state, settings=config.settings,
                plant_time_step=config.time_step, end_after=config.steps, compiled=True,
            )  # fmt: skip
            if added.witness_inputs:  # a controller reads signed distances: `clearance`
                self._add_witnesses(builder, config, added)
            added.export(builder)
            composer, self.controllers = added.composer, added.controllers
            desired = self.plant.get_desired_state_input_port(self.arm)
            builder.Connect(composer.GetOutputPort("desired_state"), desired)
            self.composer = composer
        else:
            builder.ExportInput(self.plant.get_desired_state_input_port(self.arm), "desired_state")
        if composition is not None:
            self._exclude_robot_contacts()
        builder.ExportOutput(self.scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)

    def clearance_query(self, config: WalkoutConfig, controllers):
        """The `ClearanceQuery` of a walkout on this diagram's plant: the arm's links and the
        held part against the target and the obstacles, within the largest influence
        distance [m] of those of `controllers` that read signed distances, but the held part
        against its target, which the action brings into contact."""
        from ccb.systems.clearance import ClearanceQuery

        reach = max(c.influence for c in controllers if c.needs_witnesses)  # [m]
        return ClearanceQuery(
            self.plant, self.scene_graph, config.robot.arm(config.arm).joints,
            [self.target_body, *self.obstacle_bodies], reach,
            exclude=[(self.part_body, self.target_body)],
        )  # fmt: skip

    def _add_witnesses(self, builder, config: WalkoutConfig, added) -> None:
        """Feed the controllers that read signed distances from one `WitnessSystem` of the
        walkout's `clearance_query`."""
        from ccb.systems.clearance import WitnessSystem

        readers = [s.controller for s in added.controllers.values()]
        system = builder.AddSystem(WitnessSystem(self.clearance_query(config, readers)))
        query_object = self.scene_graph.get_query_output_port()
        builder.Connect(query_object, system.GetInputPort("query_object"))
        builder.Connect(
            self.plant.get_state_output_port(self.arm), system.GetInputPort("arm_state")
        )
        for port in added.witness_inputs:
            builder.Connect(system.GetOutputPort("witnesses"), port)
        added.witness_inputs = []  # connected here, not exported

    def set_goals(self, context, goals: dict) -> None:
        """Fix each controller's `goal_<name>` input in `context` from `goals` (name -> a
        FrameGoal, or joint angles [rad]: a float, or a vector for a controller of every joint)."""
        if missing := [name for name in self.goal_names if name not in goals]:
            raise ControllerError(f"no goal for controller {missing[0]!r}")
        for name in self.goal_names:
            goal = goals[name]
            if is_real(goal):
                value = [float(goal)]
            elif isinstance(goal, np.ndarray):
                value = np.asarray(goal, dtype=float)
            else:
                value = AbstractValue.Make(goal)
            self.GetInputPort(f"goal_{name}").FixValue(context, value)

    def set_target_pose(self, plant_context, X_WT: RigidTransform) -> None:
        """Place the (world-welded) target body at X_WT (finite, rigid) in `plant_context`."""
        self._set_target_pose(plant_context, _checked_pose(X_WT, "the target pose X_WT"))

    def _set_target_pose(self, plant_context, X_WT: RigidTransform) -> None:
        """`set_target_pose` of a pose known to be good (sampled, or checked at the start)."""
        self.plant.GetFrameByName(TARGET_ANCHOR).SetPoseInParentFrame(plant_context, X_WT)

    def touches_obstacle(self, context) -> bool:
        """Whether anything penetrates an obstacle in this diagram's `context`: the arm or the
        held part (the target and the obstacles are welded to the world, so never in contact
        with each other)."""
        if not self.obstacle_geometries:
            return False
        query = self.GetOutputPort("query_object").Eval(context)
        mine = self.obstacle_geometries
        return any(p.id_A in mine or p.id_B in mine for p in query.ComputePointPairPenetration())

    def _exclude_robot_contacts(self) -> None:
        """Let the moving arm pass through itself and the held part (see the module note)."""
        plant = self.plant
        robot = [
            g
            for b in plant.GetBodyIndices(self.arm)
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))
        ]
        part = plant.GetCollisionGeometriesForBody(self.part_body)
        manager = self.scene_graph.collision_filter_manager()
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(robot)))
        manager.Apply(
            CollisionFilterDeclaration().ExcludeBetween(GeometrySet(robot), GeometrySet(part))
        )


LIMIT_SLACK = 1e-6  # [rad] a given start may lie this far outside a joint limit


def _in_turn(stages):
    """`run_stages`'s next_stage for a fixed chain: its stages in order."""
    return lambda q, trace: stages[len(trace)] if len(trace) < len(stages) else None


def _outcome(progress: Progress) -> Outcome:
    if progress.met:
        return Outcome.MET
    return Outcome.BAD_PROGRESS if progress.bad_progress else Outcome.PARTIAL


def _state(state) -> tuple:
    """(q_start, q_goal) [rad] as a result records them: plain tuples, or (None, None)."""
    if state is None:
        return None, None
    return tuple(map(float, state[0])), tuple(map(float, state[1]))


def _index_and_seed(index, seed) -> tuple[int, int]:
    """A walkout's index and seed as ints in [0, MAX_SEED] (numpy's too, never a bool), or
    an EstimatesError."""
    return non_negative_int(index, "a walkout index"), non_negative_int(seed, "a seed")


RIGID_TOLERANCE = 1e-6  # the most |RᵀR − I|, |det R − 1| and bottom-row error of a pose


def _checked_pose(X, what: str) -> RigidTransform:
    """`X` (a RigidTransform or a 4x4 matrix) as a finite, rigid RigidTransform, or a
    ControllerError naming `what` (Drake takes any 4x4 as a pose, and aborts on NaN)."""
    if isinstance(X, RigidTransform):
        M = X.GetAsMatrix4()
    else:
        M = _array(X, what)
        if M.shape != (4, 4):
            raise ControllerError(f"{what} must be a RigidTransform or a 4x4 matrix")
    if not np.isfinite(M).all():
        raise ControllerError(f"{what} contains NaN or infinite values")
    R = M[:3, :3]
    error = max(
        np.abs(R.T @ R - np.eye(3)).max(),
        abs(np.linalg.det(R) - 1.0),
        np.abs(M[3] - [0.0, 0.0, 0.0, 1.0]).max(),
    )
    if not error <= RIGID_TOLERANCE:
        raise ControllerError(f"{what} is not a rigid transform (off by {error:.2g})")
    return X if isinstance(X, RigidTransform) else RigidTransform(M)


def ready_start(
    kinematics: ArmKinematics,
    X_WF: RigidTransform,
    X_GF: RigidTransform,
    q_seed: np.ndarray,
    rng: np.random.Generator,
    distance: tuple[float, float],
    noise: float,
    joints: Mapping[int, float] | None = None,
) -> np.ndarray | None:
    """Arm angles [rad] of a ready start: the held site (X_GF in the gripper) U[distance]
    [m] above its goal pose X_WF along the goal's z axis, by IK seeded at q_seed; then each
    joint of `joints` (index -> angle [rad]) set, and every joint off by U[-noise, noise]
    [rad], within the limits. None when IK fails. Walkouts (`WalkoutWorker.sample`) and
    `ccb compose` (`run_compose`) draw ready starts with it."""
    up = RigidTransform([0.0, 0.0, rng.uniform(*distance)])
    q = kinematics.solve_ik(X_WF.multiply(up).multiply(X_GF.inverse()), q_seed)
    if q is None:
        return None
    for j, angle in (joints or {}).items():
        q[j] = angle
    lo, hi = kinematics.q_lo, kinematics.q_hi
    return np.clip(q + rng.uniform(-noise, noise, len(q)), lo, hi)


@dataclass
class _Run:
    """A composition's reusable simulation: diagram, simulator and context."""

    diagram: WalkoutDiagram
    simulator: Simulator
    context: object
    composer_context: object
    plant_context: object


class WalkoutWorker:
    """Runs walkouts of any composition of one action, reusing its diagrams and simulators."""

    def __init__(self, config: WalkoutConfig, basis=None, controllers=None):
        """`controllers` (name -> Controller) replaces the action's own, e.g. to walk out a
        single controller or one of a user's; the held part and target stay the action's."""
        from ccb.basis import CausalControlBasis, default_basis

        if not isinstance(config, WalkoutConfig):
            raise ControllerError(f"a walkout worker is built from a WalkoutConfig, not {config!r}")
        if basis is not None and not isinstance(basis, CausalControlBasis):
            raise ControllerError(f"the basis must be a CausalControlBasis, not {basis!r}")
        self.config = config.validate()
        self.basis = basis or default_basis()
        if config.action not in self.basis.connect_actions:
            raise ControllerError(f"{config.action!r} is not a connect action of the basis")
        self.task = connect_task(config.furniture, config.action, config.part or None)
        controllers_given = controllers is not None
        if controllers is None:
            names = self.basis.causal(config.action).controllers
            controllers = controllers_from_basis(self.basis, names)
        if not isinstance(controllers, Mapping):
            raise ControllerError(
                f"a walkout's controllers map names to Controllers, not {controllers!r}"
            )
        self.controllers = dict(controllers)
        if not self.controllers or not all(
            isinstance(n, str) and isinstance(c, Controller) for n, c in self.controllers.items()
        ):
            raise ControllerError("a walkout's controllers map names to Controllers")
        # The action's escape (`CausalGraph.escape`): run alone, as a recovery chain's stage;
        # the basis's own unless `controllers` replaces the action's (then only if named).
        escape = self.basis.escape_of(config.action)
        if escape is not None and not controllers_given:
            self.controllers.update(controllers_from_basis(self.basis, [escape]))
        self.escape = escape if escape in self.controllers else None
        self.allowed = tuple(n for n in self.controllers if n != self.escape)
        self.kinematics = ArmKinematics(config.robot, config.arm)
        self._checker = WalkoutDiagram(config, self.task)
        self._checker_context = self._checker.CreateDefaultContext()
        self._checker_plant = self._checker.plant.GetMyMutableContextFromRoot(self._checker_context)
        plant, held = self._checker.plant, self._checker.part_body.model_instance()
        self.X_GF = site_in_gripper(plant, held, self.task.part_site)
        X_TS = self._checker.plant.GetFrameByName(self.task.target_site).GetFixedPoseInBodyFrame()
        self._X_ST = X_TS.inverse()  # the target's body in its site frame
        self._runs: dict[Composition, _Run] = {}
        self._queries: dict = {}  # influence [m] -> the sampler plant's ClearanceQuery
        self._placed: tuple = ()  # the running walkout's obstacle poses (`_place_obstacles`)
        self._collisions = 0  # its updates in contact with one

    # --- sampling ---------------------------------------------------------------------

    def _target_pose(self, q_goal: np.ndarray) -> RigidTransform:
        """X_WT: the target placed so its site coincides with the held part's site at q'."""
        return self.site_pose(q_goal).multiply(self._X_ST)

    def site_pose(self, q: np.ndarray) -> RigidTransform:
        """X_WF of the held part's site at arm angles q [rad]."""
        return self.kinematics.gripper_pose(q).multiply(self.X_GF)

    def collision_free(self, q: np.ndarray, X_WT: RigidTransform, depth: float = 1e-3) -> bool:
        """No pair of unfiltered geometries penetrates deeper than `depth` [m]. A q that is
        not the arm's finite joint angles, or a bad pose or depth, is a ControllerError."""
        q = self.kinematics.joints(q)
        X_WT = _checked_pose(X_WT, "the target pose X_WT")
        if not (is_finite(depth) and depth >= 0):
            raise ControllerError(f"the penetration depth must be >= 0 m, not {depth!r}")
        self._park_obstacles()
        return self._collision_free(q, X_WT, depth)

    def _park_obstacles(self) -> None:
        """Park the sampler's obstacles (a walkout leaves its own placed)."""
        if self.config.obstacles:
            clutter.set_poses(self._checker.plant, self._checker_plant, ())

    def _collision_free(self, q: np.ndarray, X_WT: RigidTransform, depth: float = 1e-3) -> bool:
        """`collision_free` of arguments known to be good (the sampler's own draws)."""
        plant, ctx = self._checker.plant, self._checker_plant
        plant.SetPositions(ctx, self._checker.arm, q)
        self._checker._set_target_pose(ctx, X_WT)
        query = self._checker.GetOutputPort("query_object").Eval(self._checker_context)
        return not any(p.depth > depth for p in query.ComputePointPairPenetration())

    def sample(self, rng: np.random.Generator):
        """(q_start, q_goal, X_WT): a collision-free goal, the target placed there, and a
        collision-free start drawn from the configured distribution (`WalkoutConfig.starts`).
        A ready start near a goal that allows none (IK fails, or the arm meets itself) is
        given up after `READY_TRIES` draws for a new goal."""
        if not isinstance(rng, np.random.Generator):
            raise ControllerError(f"sampling needs a numpy Generator, not {rng!r}")
        self._park_obstacles()  # starts and goals are drawn as without them
        tries = self.config.sample_tries
        if self.config.starts == "uniform":
            q_goal, X_WT = self._goal(rng)
            for _ in range(tries):
                q_start = rng.uniform(self.kinematics.q_lo, self.kinematics.q_hi)
                if self._collision_free(q_start, X_WT):
                    return q_start, q_goal, X_WT
        else:
            for _ in range(tries):
                q_goal, X_WT = self._goal(rng)
                for _ in range(READY_TRIES):
                    q_start = self._ready_start(rng, q_goal)
                    if q_start is not None and self._collision_free(q_start, X_WT):
                        return q_start, q_goal, X_WT
        raise ModelError(f"no collision-free {self.config.starts} start in {tries} samples")

    def _goal(self, rng: np.random.Generator):
        """(q', X_WT): a collision-free goal uniform within the joint limits, the target there."""
        kin, tries = self.kinematics, self.config.sample_tries
        for _ in range(tries):
            q_goal = rng.uniform(kin.q_lo, kin.q_hi)
            X_WT = self._target_pose(q_goal)  # the held part touches the target there
            if self._collision_free(q_goal, X_WT):
                return q_goal, X_WT
        raise ModelError(f"no collision-free goal configuration in {tries} samples")

    def _ready_start(self, rng: np.random.Generator, q_goal: np.ndarray):
        """The start an execution gives a connect action: the supervisor's ready pose (the
        held part's site a distance above its goal, along the goal's z axis, by the
        supervisor's IK seeded at q', so on one IK branch as its move), then every joint off
        by U[-ready_noise, ready_noise] [rad]: its tracking error, or a bump (the assembly's
        `Fault("... compose", "bump", noise, seed=...)` draws the same). A controller whose
        goal is set from the start (screw: the wrist turned by θ) starts where its goal is
        θ away. None when IK fails."""
        c, kin = self.config, self.kinematics
        joints = {  # a goal set from the start (screw)
            j: controller.start_for(q_goal[j], kin.q_lo[j], kin.q_hi[j])
            for j, controller in self._joint_controllers()
        }
        return ready_start(
            kin, self.site_pose(q_goal), self.X_GF, q_goal, rng, c.ready_distance, c.ready_noise,
            joints,
        )  # fmt: skip

    def _joint_controllers(self):
        """(joint index, controller) of the controllers that drive one arm joint (screw)."""
        return [
            (c.joint, c)
            for c in self.controllers.values()
            if c.goal_type == "joint" and isinstance(getattr(c, "joint", None), int)
        ]

    def start_at(self, q: np.ndarray, X_WS: RigidTransform):
        """(q_start, q_goal, X_WT) for an online walkout from an execution's arm angles q
        [rad] towards the target site's pose X_WS: q' by IK near q, with the held site on
        X_WS at its nearest allowed rotation, and a goal set from the start (screw's) from q."""
        kin = self.kinematics
        q = kin.joints(q)
        X_WS = _checked_pose(X_WS, "the target site's pose X_WS")
        R_WF = self.site_pose(q).rotation().matrix()
        X_goal = RigidTransform(FrameGoal(X_WS.GetAsMatrix4(), self.task.angles).nearest(R_WF))
        q_goal = kin.solve_ik(X_goal.multiply(self.X_GF.inverse()), q)
        if q_goal is None:
            raise ControllerError("no IK solution puts the held part's site on its target")
        site = FrameGoal(X_goal.GetAsMatrix4(), self.task.angles)
        request = GoalRequest(site, q, kin.q_lo, kin.q_hi)  # execution's: no q' known
        for j, controller in self._joint_controllers():
            q_goal[j] = controller.goal(request)
        return q, q_goal, X_WS.multiply(self._X_ST)

    def prepare(self, composition) -> None:
        """Build `composition`'s diagram and Simulator now rather than at its first walkout."""
        self._simulation(Composition.parse(composition))

    def goals(self, q_start: np.ndarray, q_goal: np.ndarray) -> dict:
        """Each controller's goal (`Controller.goal`) for the site pose at q' with the
        connection's symmetry about its axis, q' known."""
        kin = self.kinematics
        q_goal = kin.joints(q_goal, "q_goal")
        X = FrameGoal(self.site_pose(q_goal).GetAsMatrix4(), self.task.angles)
        connect = {n: c for n, c in self.controllers.items() if n != self.escape}
        return goals_for(connect, GoalRequest(X, q_start, kin.q_lo, kin.q_hi, q_goal))

    # --- runs -------------------------------------------------------------------------

    def run(
        self,
        composition,
        index: int = 0,
        seed: int = 0,
        start=None,
        path: list | None = None,
        *,
        paired: bool = False,
    ) -> WalkoutResult:
        """One walkout of `composition`, or of a chain (`Chain`: its stages in turn within
        the T updates, `run_stages`); `start` = (q_start, q_goal, X_WT) overrides sampling.
        `paired` draws the start from the index alone (`walkout_seed(seed, PAIRED, index)`),
        so every entry's walkout `index` starts from the same (s, s'), and records that seed.
        A `path` list (dynamic, one composition only) receives the arm's angles [rad] at
        every update instant. The result records the start and goal angles, q and q' [rad].

        A fault inside the walkout (`is_walkout_fault`: no collision-free sample, a solver
        failure, a composition the action does not allow, ...) is recorded as outcome
        `failed`. A bug raises, with the walkout named in a note: the run must not count
        it as an outcome. So does bad input: a `start` that is not two finite joint vectors
        within the joint limits and a finite pose, a `path` that is no list or on a kinematic
        walkout, or an index or seed that is no integer in [0, 2**63) (an EstimatesError).
        """
        entry = parse_entry(composition)
        label = entry.label
        index, seed = _index_and_seed(index, seed)
        wseed = walkout_seed(seed, PAIRED if paired else label, index)
        if start is not None:
            start = self._checked_start(start)
        if path is not None and not (
            isinstance(path, list)
            and self.config.fidelity == "dynamic"
            and not isinstance(entry, Chain)
        ):
            raise ControllerError(
                "a path is a list, recorded by dynamic walkouts only (not chains)"
            )

        def body(q_start, q_goal, X_WT):
            stages = self.stages_of(entry)
            if len(stages) == 1:
                return self._run_one(stages[0], q_start, q_goal, X_WT, path)[0], None
            progress, trace = self.run_stages(_in_turn(stages), q_start, q_goal, X_WT)
            return progress, tuple(label for label, _ in trace)

        return self._walkout(label, index, wseed, start, body)

    def _walkout(self, label: str, index: int, wseed: int, start, body) -> WalkoutResult:
        """One walkout's result: from `start` (None: sampled from `wseed`), `body(q_start,
        q_goal, X_WT)` gives (Progress, the stages that ran or None). A fault is a failed
        result; a bug raises with the walkout named in a note (`run`)."""
        started, state = time.perf_counter(), None
        self._placed, self._collisions = (), 0  # this walkout's obstacles, and their count
        try:
            q_start, q_goal, X_WT = start or self.sample(np.random.default_rng(wseed))
            state = (q_start, q_goal)
            self.kinematics.check_reachable(self.site_pose(q_goal).translation(), self.X_GF)
            self._placed = self._place_obstacles(wseed, q_start, q_goal, X_WT)
            progress, ran = body(q_start, q_goal, X_WT)
            return WalkoutResult(
                label, index, wseed, _outcome(progress), progress.phi_start, progress.phi,
                progress.updates, time.perf_counter() - started, None, *_state(state), ran,
                collisions=self._collisions if self.config.obstacles else None,
            )  # fmt: skip
        except Exception as e:  # a fault is a failed walkout; a bug ends the run
            if not is_walkout_fault(e):
                e.add_note(f"in walkout {index} of {label} (walkout seed {wseed})")
                raise
            error = f"{type(e).__name__}: {e}".splitlines()[0]
            return WalkoutResult(
                label, index, wseed, Outcome.FAILED, math.nan, math.nan, 0,
                time.perf_counter() - started, error or traceback.format_exc(limit=1),
                *_state(state),
            )  # fmt: skip

    def _place_obstacles(self, wseed: int, q_start, q_goal, X_WT) -> tuple:
        """The walkout's obstacle poses (`ccb.diagrams.obstacles`), each clear of the arm and
        the held part at the start and at the goal, drawn from the walkout seed's obstacle
        stream; left placed in the sampler's context. A ModelError (a failed walkout) when
        one finds no such place in the sample tries."""
        if not (count := self.config.obstacles):
            return ()
        rng = np.random.default_rng([wseed, clutter.STREAM])
        p_start, p_goal = (self.site_pose(q).translation() for q in (q_start, q_goal))
        plant, ctx, checker = self._checker.plant, self._checker_plant, self._checker
        checker._set_target_pose(ctx, X_WT)
        placed: list = []
        for k in range(count):
            for _ in range(self.config.sample_tries):
                X = clutter.candidate(rng, p_start, p_goal)
                clutter.set_poses(plant, ctx, [*placed, X])
                if not any(self.touches_obstacle(q) for q in (q_start, q_goal)):
                    placed.append(X)
                    break
            else:
                raise ModelError(
                    f"no place for obstacle {k} clear of the start and the goal in "
                    f"{self.config.sample_tries} draws"
                )
        return tuple(placed)

    @property
    def obstacle_poses(self) -> tuple:
        """The obstacles of the last walkout, X_WO each (RigidTransforms; () without)."""
        return self._placed

    def touches_obstacle(self, q) -> bool:
        """Whether the arm at q [rad] or its held part touches an obstacle of the last
        walkout (the sampler's plant, the target and the obstacles as it placed them)."""
        self._checker.plant.SetPositions(self._checker_plant, self._checker.arm, q)
        return self._checker.touches_obstacle(self._checker_context)

    def run_recovery(self, index: int, seed: int, policy) -> WalkoutResult:
        """The recovery selector's walkout from paired start `index` (as `run(...,
        paired=True)`): the composition `policy.select` ranks first at the start; on bad
        progress, re-select at the state it stopped in among the compositions and recovery
        chains, excluding each one that failed, at most `policy.switches` times; T updates
        in all. Its label is `RECOVERY`; `stages` records the stages that ran."""
        index, seed = _index_and_seed(index, seed)

        def body(q_start, q_goal, X_WT):
            queue, failed, chosen = [], [], []

            def next_stage(q, trace):
                if queue:
                    return queue.pop(0)
                if trace:  # the last connect stalled (a met one ends the run)
                    if len(chosen) > policy.switches:
                        return None
                    failed.append(chosen[-1])
                labels = policy.compositions if not trace else policy.entries
                if (label := policy.select(q, q_goal, labels, failed)) is None:
                    return None
                chosen.append(label)
                queue.extend(self.stages_of(parse_entry(label)))
                return queue.pop(0)

            progress, trace = self.run_stages(next_stage, q_start, q_goal, X_WT)
            return progress, tuple(label for label, _ in trace)

        return self._walkout(RECOVERY, index, walkout_seed(seed, PAIRED, index), None, body)

    def stages_of(self, entry) -> tuple[Composition, ...]:
        """The compositions `entry` runs, checked: a composition of the action's controllers,
        or a chain of such and of the action's escape run alone (ControllerError else)."""
        stages = entry.stages if isinstance(entry, Chain) else (entry,)
        for stage in stages:
            if self.escape is not None and stage.priority == (self.escape,):
                continue
            stage.validate_for(self.allowed)
        return stages

    def is_escape(self, stage: Composition) -> bool:
        """Whether `stage` is the action's escape move (not a connect)."""
        return self.escape is not None and stage.priority == (self.escape,)

    def run_stages(self, next_stage, q_start, q_goal, X_WT):
        """Run stages in turn from (q_start, q_goal, X_WT) within T updates in all:
        ``next_stage(q, trace)`` gives each (a Composition; None ends) from the arm's angles
        q [rad] where the last one stopped and the trace so far (below). A connect
        stage that meets its objectives ends the run; one that stalls, and any escape move,
        goes on to the next stage from the arm's state where it stopped (positions and
        velocities); an escape whose ready pose no IK reaches is skipped (its Progress None).
        Returns (Progress, [(stage label, its Progress)...]): met if a connect
        met; else the last connect's outcome, partial when the T updates ran out. φ_start is
        the first connect stage's φ_a(s), since an escape's potential is not the action's."""
        q, v, left, trace = np.array(q_start, dtype=float), None, self.config.steps, []
        total = Progress()
        while left > 0:
            if (stage := next_stage(q, trace)) is None:
                break
            if self.is_escape(stage):
                try:
                    goals = {self.escape: self._escape_goal(q, q_goal)}
                except ControllerError:  # no IK reaches the ready pose: go on without it
                    trace.append((stage.label, None))
                    continue
            else:
                goals = self.goals(q, q_goal)
            progress, q, v = self._run_stage(stage, q, v, goals, X_WT, left)
            trace.append((stage.label, progress))
            left -= progress.updates
            total.updates += progress.updates
            if self.is_escape(stage):
                continue
            if not math.isfinite(total.phi_start):
                total.phi_start = progress.phi_start
            total.phi, total.met, total.bad_progress = (
                progress.phi,
                progress.met,
                progress.bad_progress,
            )
            if progress.met:
                break
        if not total.met and left <= 0:
            total.bad_progress = False  # the updates ran out: partial
        return total, trace

    def _escape_goal(self, q: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
        """The escape controller's goal (`ReadyController`): IK of the ready pose near q."""
        X_FG = self.X_GF.inverse()

        def ik(X_WF, seed):
            return self.kinematics.solve_ik(RigidTransform(X_WF).multiply(X_FG), seed)

        kin = self.kinematics
        site = FrameGoal(self.site_pose(q_goal).GetAsMatrix4(), self.task.angles)
        request = GoalRequest(site, q, kin.q_lo, kin.q_hi, q_goal, ik=ik)
        return self.controllers[self.escape].goal(request)

    def _run_one(self, composition, q_start, q_goal, X_WT, path=None):
        """One composition from rest at q_start: (Progress, q_end, v_end)."""
        goals = self.goals(q_start, q_goal)
        return self._run_stage(composition, q_start, None, goals, X_WT, self.config.steps, path)

    def _run_stage(self, composition, q, v, goals, X_WT, steps, path=None):
        """`composition` from arm angles q [rad] and velocities v [rad/s] (None: at rest)
        for at most `steps` updates: (Progress, q_end, v_end)."""
        if self.config.fidelity == "kinematic":
            progress, q_end = self._run_kinematic(composition, q, goals, X_WT, steps)
            return progress, q_end, None
        return self._run_dynamic(composition, q, goals, X_WT, path, v, steps)

    def _checked_start(self, start):
        """A given start (q_start, q_goal, X_WT) with q as float vectors and X_WT as a
        RigidTransform, or a ControllerError (Drake aborts on NaN or misshapen positions)."""
        try:
            q_start, q_goal, X_WT = start
        except (TypeError, ValueError):
            raise ControllerError(
                "a walkout start is (q_start, q_goal, X_WT): two joint vectors [rad] and a pose"
            ) from None
        kin = self.kinematics
        q_start, q_goal = kin.joints(q_start, "q_start"), kin.joints(q_goal, "q_goal")
        for what, q in (("q_start", q_start), ("q_goal", q_goal)):
            if not np.all((kin.q_lo - LIMIT_SLACK <= q) & (q <= kin.q_hi + LIMIT_SLACK)):
                raise ControllerError(
                    f"{what} must be within the arm's joint limits, not {q.tolist()}"
                )
        return q_start, q_goal, _checked_pose(X_WT, "a start's target pose X_WT")

    def _run_kinematic(self, composition: Composition, q_start, goals, X_WT, steps: int):
        """Integrate the composed command with perfect tracking, no dynamics or contact, for
        at most `steps` updates: (Progress, q_end). Controllers that read signed distances
        get them from the sampler's plant (the whole robot, the target at X_WT)."""
        kin = self.kinematics
        composer = Composer(kin.q_lo, kin.q_hi, kin.v_max, self.config.settings)
        controllers = [self.controllers[n] for n in composition.priority]
        q = np.array(q_start, dtype=float)
        progress = Progress()
        counting = bool(self.config.obstacles)
        witnesses = self._witnesses_at(controllers)
        if counting or witnesses:  # the sampler's context: the target, this walkout's obstacles
            self._checker._set_target_pose(self._checker_plant, X_WT)
            clutter.set_poses(self._checker.plant, self._checker_plant, self._placed)
        if CompiledUpdate.supports(controllers):  # the hot path: one compiled call an update
            compiled = CompiledUpdate(composer, controllers, kin.chain)
            tasks = compiled.pack([goals[n] for n in composition.priority])
            X_GF = self.X_GF.GetAsMatrix4()
            for k in range(steps):
                if counting and k:  # the state at update k, as dynamic walkouts see it
                    self._collisions += self.touches_obstacle(q)
                q = q + compiled.update(q, q, X_GF, tasks, progress)[0]
                if progress.done:
                    break
            return progress, q
        pairs = [(c.step, goals[n]) for c, n in zip(controllers, composition.priority, strict=True)]
        frame_state, compose, X_GF = kin.frame_state, composer.step, self.X_GF
        for k in range(steps):
            if counting and k:  # the state at update k, as dynamic walkouts see it
                self._collisions += self.touches_obstacle(q)
            frame = frame_state(q, X_GF)
            if witnesses is not None:
                frame = replace(frame, witnesses=witnesses(q))
            q = q + compose([step(frame, goal) for step, goal in pairs], q, progress)
            if progress.done:
                break
        return progress, q

    def _witnesses_at(self, controllers):
        """None when none of `controllers` reads signed distances; else a function of arm
        angles q [rad] to the `Witnesses` there, on the sampler's plant as it is (the caller
        places the target and the obstacles; the query is built once per influence)."""
        if not any(c.needs_witnesses for c in controllers):
            return None
        reach = max(c.influence for c in controllers if c.needs_witnesses)
        if (query := self._queries.get(reach)) is None:
            query = self._queries[reach] = self._checker.clearance_query(self.config, controllers)
        plant, ctx, arm = self._checker.plant, self._checker_plant, self._checker.arm

        def at(q):
            plant.SetPositions(ctx, arm, q)
            return query.witnesses(ctx)

        return at

    def _simulation(self, composition: Composition) -> _Run:
        if (run := self._runs.get(composition)) is None:
            diagram = WalkoutDiagram(
                self.config, self.task, composition, self.controllers, self.kinematics
            )
            context = diagram.CreateDefaultContext()
            diagram.GetInputPort("grasp").FixValue(context, self.X_GF)
            simulator = Simulator(diagram, context)
            sub = diagram.composer.GetMyContextFromRoot(context)
            run = _Run(
                diagram, simulator, context, sub, diagram.plant.GetMyMutableContextFromRoot(context)
            )
            self._runs[composition] = run
        return run

    def _run_dynamic(self, composition, q_start, goals, X_WT, path=None, v_start=None, steps=None):
        """Simulate from (q_start, v_start) [rad, rad/s] for at most `steps` updates (None:
        T): (Progress, q_end, v_end)."""
        run = self._simulation(composition)
        d, context = run.diagram, run.context
        context.SetTime(0.0)
        d.plant.SetPositions(run.plant_context, d.arm, q_start)
        v0 = np.zeros(len(q_start)) if v_start is None else v_start
        d.plant.SetVelocities(run.plant_context, d.arm, v0)
        d._set_target_pose(run.plant_context, X_WT)
        if self.config.obstacles:
            clutter.set_poses(d.plant, run.plant_context, self._placed)
        d.set_goals(context, goals)
        composer = d.composer
        steps = self.config.steps if steps is None else min(steps, self.config.steps)
        period = composer.period

        counting, seen = bool(self.config.obstacles), [0]  # update instants passed

        def at_update(root):  # at each update instant: the arm's path, an obstacle touched
            if (k := round(root.get_time() / period)) > seen[0]:
                if abs(root.get_time() - k * period) < 1e-6 * period:  # the k-th update instant
                    seen[0] = k
                    if path is not None:
                        path.append(d.plant.GetPositions(run.plant_context, d.arm))
                    if counting:
                        self._collisions += d.touches_obstacle(context)
            return EventStatus.DidNothing()

        # The composition ends the run at its last update (`end_after`): no monitor to call,
        # unless a path is recorded or obstacle contacts are counted.
        if path is None and not counting:
            run.simulator.clear_monitor()
        else:
            run.simulator.set_monitor(at_update)
        run.simulator.Initialize()
        # Updates fall at 0, P, 2P, ...: the run's k-th is at (k - 1) P, and the composition
        # ends the run at its T-th (`end_after`); a shorter budget stops half a period after.
        horizon = steps + 0.5 if steps == self.config.steps else steps - 0.5
        run.simulator.AdvanceTo(horizon * period)
        s = composer.status(context)
        progress = Progress(
            updates=s["updates"], phi=s["phi"], phi_start=s["phi_start"],
            met=s["met"], bad_progress=s["bad_progress"],
        )  # fmt: skip
        q = d.plant.GetPositions(run.plant_context, d.arm)
        return progress, q, d.plant.GetVelocities(run.plant_context, d.arm)

    def pointwise(self, composition, index: int = 0, seed: int = 0) -> float:
        """The paper's point-wise prediction from one sampled (s, s'): one controller update."""
        from ccb.nullspace import pointwise_prediction

        composition = Composition.parse(composition).validate_for(self.allowed)
        index, seed = _index_and_seed(index, seed)
        rng = np.random.default_rng(walkout_seed(seed, composition.label, index))
        q_start, q_goal, _ = self.sample(rng)
        goals = self.goals(q_start, q_goal)
        frame = self.kinematics.frame_state(q_start, self.X_GF)
        steps = [self.controllers[n].step(frame, goals[n]) for n in composition.priority]
        return pointwise_prediction([(t.J, t.dx) for t in steps])
