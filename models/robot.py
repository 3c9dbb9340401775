"""Robot descriptions: everything ccb knows about a robot, as one typed YAML file.

A description names the model file (a ``package://example-robot-data/...`` URL or a path,
relative to the YAML), the pose its base frame is welded at, the joints frozen everywhere,
and, per arm, its joints (base to tip, 6 or 7 revolute), its gripper frame, its fingers, its
neutral pose and PD gains, and the workspace the station lays out for it: the work table and
the placement bounds of the parts. The shipped descriptions are ``models/robots/<name>.yaml``
(`robot_names`); `load_robot` takes a name or a path. Nothing outside these files names a
robot's joint or link.

The gripper frame G follows the furniture's grasp convention (``models/furniture/FORMAT.md``):
z out of the gripper towards the fingertips, y along the finger motion. A robot whose tool
frame differs sets `ArmDescription.gripper_offset`, the pose of G in that frame.
"""

import dataclasses as dc
import functools
import hashlib
import math
from pathlib import Path

from ccb.checks import is_finite, is_integer, is_real
from ccb.errors import ModelError
from ccb.io import MAX_YAML_BYTES, load_yaml, read_bounded

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"
DEFAULT_ROBOT = "baxter"
ARM_DOFS = (6, 7)  # the serial arms the compiled chain and the walkouts support


@dc.dataclass
class Pose:
    """A rigid pose: translation xyz [m], then roll-pitch-yaw rpy [rad] (Drake's order)."""

    xyz: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def transform(self):
        """This pose as a Drake RigidTransform."""
        from pydrake.math import RigidTransform, RollPitchYaw

        if self.rpy == [0.0, 0.0, 0.0]:  # exactly the identity rotation, as Drake's default
            return RigidTransform(list(self.xyz))
        return RigidTransform(RollPitchYaw(self.rpy), list(self.xyz))

    @property
    def identity(self) -> bool:
        """Whether this is the identity pose."""
        return list(self.xyz) == [0.0, 0.0, 0.0] and list(self.rpy) == [0.0, 0.0, 0.0]


@dc.dataclass
class Fingers:
    """A parallel gripper: prismatic finger joints driven together by one opening [m].

    A finger joint's position is ``sign * opening``; the fingertips are ``gap_closed +
    2 * opening`` apart. `open` and `closed` are the opening's range [m]. A robot without
    fingers lists none: its grasps are the station's weld alone."""

    joints: list[str] = dc.field(default_factory=list)
    signs: list[float] = dc.field(default_factory=list)  # one per joint, ±1
    open: float = 0.0  # [m] the opening fully open
    closed: float = 0.0  # [m] the opening closed
    gap_closed: float = 0.0  # [m] between the fingertips at opening 0
    kp: float = 200.0  # [N/m] implicit PD stiffness of each finger joint
    kd: float = 10.0  # [N s/m]

    def opening_for(self, width: float, clearance: float = 0.001) -> float:
        """The opening [m] that leaves the fingertips `width` [m] apart, less `clearance`."""
        return float(min(self.open, max(self.closed, (width - clearance - self.gap_closed) / 2.0)))


@dc.dataclass
class Placement:
    """Bounds of the seeded random placement of parts on the work table (world frame)."""

    # Bounds of each free part's grasp point [m] and yaw [rad], and the disc [m] in which the
    # gripper reaches it top-down.
    x: list[float] = dc.field(default_factory=lambda: [0.45, 0.75])
    y: list[float] = dc.field(default_factory=lambda: [-0.75, -0.10])
    reach_center: list[float] = dc.field(default_factory=lambda: [0.0, -0.3])
    reach_radius: float = 0.80
    yaw: list[float] = dc.field(default_factory=lambda: [-math.pi, math.pi])
    # Bounds of a jig part's origin [m] and yaw [rad], so that all its sites stay in reach.
    jig_x: list[float] = dc.field(default_factory=lambda: [0.59, 0.60])
    jig_y: list[float] = dc.field(default_factory=lambda: [-0.22, -0.18])
    jig_yaw: list[float] = dc.field(default_factory=lambda: [-0.05, 0.05])
    clearance: float = 0.03  # [m] kept free between part footprints
    max_tries: int = 2000  # rejection-sampling budget for one station


@dc.dataclass
class Workspace:
    """Where the station puts the work table and the parts for one arm."""

    work_table_x: float = 0.66  # [m] of the table's centre in front of the robot
    work_table_height: float = 0.76  # [m] of its upper surface above the floor
    work_table_size: list[float] = dc.field(default_factory=lambda: [0.8, 1.8])  # [m] x, y
    placement: Placement = dc.field(default_factory=Placement)


@dc.dataclass
class ArmDescription:
    """One arm: its joints, gripper, neutral pose, gains and workspace."""

    name: str = ""
    joints: list[str] = dc.field(default_factory=list)  # base to tip, revolute
    gripper_frame: str = ""  # the tool frame (see the module note)
    gripper_offset: Pose = dc.field(default_factory=Pose)  # G in `gripper_frame`
    fingers: Fingers = dc.field(default_factory=Fingers)
    neutral: list[float] = dc.field(default_factory=list)  # [rad], one per joint
    kp: float = 400.0  # [N m/rad] implicit PD stiffness of every arm joint
    kd: float = 40.0  # [N m s/rad]
    workspace: Workspace = dc.field(default_factory=Workspace)

    @property
    def num_joints(self) -> int:
        """The arm's joints."""
        return len(self.joints)

    @property
    def gripper(self) -> str:
        """The name of the frame ccb calls the gripper frame G (a frame it adds when the
        description offsets it from the tool frame)."""
        return self.gripper_frame if self.gripper_offset.identity else f"ccb_{self.name}_gripper"


@dc.dataclass
class RobotDescription:
    """A robot: its model, base weld, frozen joints and arms (see the module note)."""

    name: str = ""
    model: str = ""  # package://example-robot-data/... or a path relative to the YAML
    base_frame: str = ""
    base_pose: Pose = dc.field(default_factory=Pose)  # of `base_frame` in the world
    gravity: bool = False  # False: gravity off on the robot, standing in for its compensation
    freeze: dict[str, float] = dc.field(default_factory=dict)  # joint -> [rad] or [m], always
    # Links whose coarse collision hulls the arms pass through in the station (a torso's
    # convex hull fills the space the arms really move in); walkout samples keep them.
    body_links: list[str] = dc.field(default_factory=list)
    arms: list[ArmDescription] = dc.field(default_factory=list)
    source: str = dc.field(default="", compare=False)  # the YAML file it was loaded from

    def __hash__(self) -> int:  # by content: a walkout config holding one is a cache key
        return hash(self.fingerprint)

    def arm(self, name: str | None = None) -> "ArmDescription":
        """The arm called `name`, or the first arm for None or ""; a ModelError otherwise."""
        if name in (None, ""):
            return self.arms[0]
        for arm in self.arms:
            if arm.name == name:
                return arm
        names = ", ".join(a.name for a in self.arms)
        raise ModelError(f"robot {self.name!r} has no arm {name!r}; it has: {names}")

    @property
    def arm_names(self) -> tuple[str, ...]:
        """Every arm's name, in the description's order."""
        return tuple(a.name for a in self.arms)

    @property
    def fingerprint(self) -> str:
        """SHA-256 of the description's content (not where it was read from)."""
        from pydrake.common.yaml import yaml_dump_typed

        return hashlib.sha256(yaml_dump_typed(dc.replace(self, source="")).encode()).hexdigest()

    def model_path(self) -> str:
        """The model as a URL (package://) or an absolute path."""
        if self.model.startswith("package://") or not self.source:
            return self.model
        return str((Path(self.source).parent / self.model).resolve())

    def validate(self) -> "RobotDescription":
        """This description, or a ModelError naming its first bad field."""
        what = f"robot {self.name!r}"
        if not (isinstance(self.name, str) and self.name):
            raise ModelError("a robot description needs a name")
        for field in ("model", "base_frame"):
            if not (isinstance(getattr(self, field), str) and getattr(self, field)):
                raise ModelError(f"{what} needs a {field}")
        _pose(self.base_pose, f"the base_pose of {what}")
        for joint, value in self.freeze.items():
            if not is_finite(value):
                raise ModelError(f"{what} freezes {joint!r} at a non-number {value!r}")
        if not self.arms:
            raise ModelError(f"{what} has no arms")
        names = [a.name for a in self.arms]
        if len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ModelError(f"the arms of {what} need distinct names, not {names}")
        for arm in self.arms:
            _check_arm(arm, f"arm {arm.name!r} of robot {self.name!r}")
        return self


def _pose(pose, what: str) -> None:
    if not isinstance(pose, Pose) or not all(
        len(v) == 3 and all(is_finite(x) for x in v) for v in (pose.xyz, pose.rpy)
    ):
        raise ModelError(f"{what} must be xyz [m] and rpy [rad], three finite numbers each")


def _check_arm(arm: ArmDescription, what: str) -> None:
    n = len(arm.joints)
    if n not in ARM_DOFS or len(set(arm.joints)) != n:
        raise ModelError(f"{what} must name 6 or 7 distinct joints, not {arm.joints}")
    if not arm.gripper_frame:
        raise ModelError(f"{what} needs a gripper_frame")
    _pose(arm.gripper_offset, f"the gripper_offset of {what}")
    if len(arm.neutral) != n or not all(is_finite(v) for v in arm.neutral):
        raise ModelError(f"the neutral pose of {what} must be {n} finite angles [rad]")
    for gain in ("kp", "kd"):
        if not (is_finite(getattr(arm, gain)) and getattr(arm, gain) > 0):
            raise ModelError(f"the {gain} of {what} must be positive")
    f = arm.fingers
    if len(f.signs) != len(f.joints) or not all(s in (1.0, -1.0) for s in f.signs):
        raise ModelError(f"the fingers of {what} need a sign (1 or -1) for each finger joint")
    if not all(is_finite(v) for v in (f.open, f.closed, f.gap_closed, f.kp, f.kd)) or not (
        0 <= f.closed <= f.open and f.gap_closed >= 0 and f.kp > 0 and f.kd > 0
    ):
        raise ModelError(
            f"the fingers of {what} need 0 <= closed <= open [m], gap_closed >= 0, positive gains"
        )
    w = arm.workspace
    if not (
        all(is_finite(v) for v in (w.work_table_x, w.work_table_height))
        and len(w.work_table_size) == 2
        and all(is_finite(v) and v > 0 for v in w.work_table_size)
        and w.work_table_height > 0
    ):
        raise ModelError(f"the work table of {what} needs a finite x, a height and a size > 0 [m]")
    p = w.placement
    for name in ("x", "y", "reach_center", "yaw", "jig_x", "jig_y", "jig_yaw"):
        value = getattr(p, name)
        if len(value) != 2 or not all(is_real(v) and math.isfinite(v) for v in value):
            raise ModelError(f"placement.{name} of {what} must be two finite numbers")
    if not (is_integer(p.max_tries) and p.max_tries > 0 and is_finite(p.reach_radius)):
        raise ModelError(f"the placement of {what} needs a reach_radius and max_tries > 0")


def robot_names() -> tuple[str, ...]:
    """The shipped robots, by name."""
    return tuple(sorted(p.stem for p in ROBOTS_DIR.glob("*.yaml")))


def load_robot(robot=DEFAULT_ROBOT) -> RobotDescription:
    """A robot description: a shipped robot's name, a YAML file's path, or a description
    (validated and returned). A ModelError, one sentence, for anything else."""
    if isinstance(robot, RobotDescription):
        return robot.validate()
    if isinstance(robot, str) and robot in robot_names():
        path = ROBOTS_DIR / f"{robot}.yaml"
    elif isinstance(robot, str | Path) and (
        str(robot).endswith((".yaml", ".yml")) or "/" in str(robot)
    ):
        path = Path(robot)
        if not path.is_file():
            raise ModelError(f"the robot description {str(path)!r} is not a file")
    else:
        names = ", ".join(robot_names())
        raise ModelError(f"unknown robot {robot!r}; choose one of {names}, or a YAML file")
    path = path.resolve()
    stat = path.stat()
    return _load(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=32)
def _load(path: str, mtime_ns: int, size: int) -> RobotDescription:
    """The description at `path` (cached per file version)."""
    from pydrake.common.yaml import yaml_load_typed

    try:
        text = read_bounded(Path(path), MAX_YAML_BYTES).decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ModelError(f"cannot read the robot description {path!r}: {e}") from None
    data = load_yaml(text, ModelError, f"the robot description {path!r}")
    if not isinstance(data, dict):
        raise ModelError(f"the robot description {path!r} must be a mapping")
    try:
        robot = yaml_load_typed(schema=RobotDescription, data=text)
    except Exception as e:  # yaml_load_typed raises RuntimeError, TypeError or yaml errors
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ModelError(f"the robot description {path!r} is malformed: {first}") from None
    robot.source = path
    return robot.validate()
