"""Baxter from `example-robot-data`, made loadable by Drake.

The URDF ships Collada (`.dae`) meshes, which Drake cannot read: the two DAE collision
meshes fail a SceneGraph build and DAE visuals are dropped. At first use we convert every
mesh to OBJ (visuals decimated, so that a Meshcat recording stays small), rewrite the URDF to
point at them (by paths relative to the URDF, so the cache names none of its own location),
and keep both in a cache directory. The cache is built in a temporary directory and renamed
into place, so concurrent first uses never see a half-written cache, and it is rebuilt
whenever its manifest is missing, malformed or does not match the SHA-256 of every file.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from ccb.checks import is_finite
from ccb.errors import ModelError

ARM_JOINT_SUFFIXES = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
SIDES = ("right", "left")
# The implicit PD gains of every arm joint, in the station and in the walkouts alike.
ARM_KP = 400.0  # [N m / rad]
ARM_KD = 40.0  # [N m s / rad]
# Baxter's neutral pose [rad] (Rethink's "untuck" pose), per arm in s0..w2 order.
NEUTRAL_ARM_Q = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)
# Finger joint travel [m]: 0 is closed, FINGER_OPEN is fully open.
FINGER_OPEN = 0.020833
_CACHE_FORMAT = 5  # bump when the conversion or the manifest below changes
_VISUAL_MAX_FACES = 1500  # per visual mesh, after decimation
_URDF_PACKAGE = "package://example-robot-data/robots/baxter_description/"


def finger_opening_for(width: float, clearance: float = 0.001) -> float:
    """The finger joint travel [m] that leaves the fingertips `width` [m] apart, less clearance.

    The fingertips are 6.5 mm apart closed and 48 mm fully open, each finger moving its
    joint's travel (measured on this URDF in Drake).
    """
    return float(min(FINGER_OPEN, max(0.0, (width - clearance - 0.0065) / 2.0)))


def arm_joint_names(side: str) -> tuple[str, ...]:
    """The seven arm joints of one side, shoulder to wrist: `right_s0` ... `right_w2`."""
    _check_side(side)
    return tuple(f"{side}_{s}" for s in ARM_JOINT_SUFFIXES)


def finger_joint_names(side: str) -> tuple[str, str]:
    """The two prismatic finger joints of one side's electric gripper."""
    _check_side(side)
    g = side[0]
    return (f"{g}_gripper_l_finger_joint", f"{g}_gripper_r_finger_joint")


def gripper_frame_name(side: str) -> str:
    """The end-effector frame between the fingertips: z out of the gripper, y along the fingers."""
    _check_side(side)
    return f"{side}_gripper"


def _check_side(side: str) -> None:
    if side not in SIDES:
        raise ModelError(f"unknown arm side {side!r}; choose 'right' or 'left'")


def description_dir() -> Path:
    """The installed `baxter_description` folder of example-robot-data."""
    rel = Path("cmeel.prefix/share/example-robot-data/robots/baxter_description")
    for entry in map(Path, sys.path):
        if (entry / rel / "urdf" / "baxter.urdf").is_file():
            return entry / rel
    raise ModelError("cannot find Baxter's URDF: install the package 'example-robot-data'")


def cache_root() -> Path:
    """Where converted models live: $CCB_CACHE_DIR, else $XDG_CACHE_HOME/ccb, else ~/.cache/ccb.

    The directory must be an absolute path of UTF-8 text: a relative CCB_CACHE_DIR (or home)
    or one that is not UTF-8 is refused with a ModelError; a relative XDG_CACHE_HOME is
    ignored, as the XDG specification says.
    """
    if env := os.environ.get("CCB_CACHE_DIR"):
        return _checked_root(env, "CCB_CACHE_DIR")
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and os.path.isabs(xdg):
        return _checked_root(xdg, "XDG_CACHE_HOME") / "ccb"
    try:
        home = str(Path.home())
    except (RuntimeError, KeyError):  # no HOME and no password entry
        raise ModelError(
            "cannot find a home directory for the model cache; set CCB_CACHE_DIR"
        ) from None
    return _checked_root(home, "the home directory") / ".cache" / "ccb"


def _checked_root(value: str, name: str) -> Path:
    """`value` as a Path; a ModelError unless it is absolute UTF-8 text."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:  # os.environ holds undecodable bytes as surrogates
        raise ModelError(
            f"{name} is not UTF-8 text; set CCB_CACHE_DIR to an absolute UTF-8 path"
        ) from None
    if not os.path.isabs(value):
        raise ModelError(f"{name} must be an absolute path, not {value!r}")
    return Path(value)


@dataclass(frozen=True)
class BaxterModel:
    """The converted model: the rewritten URDF and facts read off it."""

    urdf: Path
    base_height: float  # [m] height of the `base` frame that stands the pedestal on the floor
    effort_limits: dict[str, float]  # [N m] of each arm joint, from the URDF


@cache
def baxter_model() -> BaxterModel:
    """The cached Drake-ready Baxter, converting it first if needed (or the cache is broken).

    Raises ModelError, one sentence, when the cache directory is refused (`cache_root`) or
    cannot be written.
    """
    src = description_dir()
    root = cache_root()
    key = hashlib.sha256(f"{_CACHE_FORMAT}:".encode() + os.fsencode(src.resolve())).hexdigest()[:12]
    target = root / f"baxter-{key}"
    manifest = _read_manifest(target)
    if manifest is None:
        try:
            _build_cache(src, target)
        except OSError as e:
            why = e.strerror or type(e).__name__
            raise ModelError(
                f"cannot write the Baxter model cache in {str(root)!r}: {why}; "
                "set CCB_CACHE_DIR to a writable absolute path"
            ) from None
        manifest = _read_manifest(target)
        if manifest is None:
            raise ModelError(f"the Baxter model cache at {str(target)!r} could not be built")
    return BaxterModel(
        urdf=target / "baxter.urdf",
        base_height=manifest["base_height"],
        effort_limits=manifest["effort_limits"],
    )


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _read_manifest(target: Path) -> dict | None:
    """The cache's manifest, or None when it is missing, unreadable, malformed, of another
    format, or any file's SHA-256 differs from the one it lists (a mesh corrupted in place,
    a truncated write)."""
    try:
        manifest = json.loads((target / "manifest.json").read_text(encoding="utf-8"))
        if not isinstance(manifest, dict) or manifest.get("format") != _CACHE_FORMAT:
            return None
        limits, files = manifest["effort_limits"], manifest["files"]
        arm_joints = {n for side in SIDES for n in arm_joint_names(side)}
        if not (
            is_finite(manifest["base_height"])
            and isinstance(limits, dict)
            and set(limits) == arm_joints
            and all(is_finite(v) and v > 0 for v in limits.values())
            and isinstance(files, dict)
            and "baxter.urdf" in files
        ):
            return None
        for rel, digest in files.items():
            path = target / rel
            if Path(rel).is_absolute() or ".." in Path(rel).parts or not path.is_file():
                return None
            if _sha256(path) != digest:
                return None
        return manifest
    except (OSError, ValueError, KeyError, TypeError, RecursionError):  # bad JSON or UTF-8
        return None


def _build_cache(src: Path, target: Path) -> None:
    """Convert into a temporary sibling directory, then rename it into place atomically."""
    if target.parent.exists() and not target.parent.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(target.parent))
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=target.name + ".tmp-", dir=target.parent))
    try:
        urdf_text = (src / "urdf" / "baxter.urdf").read_text(encoding="utf-8")
        collision_meshes = _collision_mesh_paths(urdf_text)
        mesh_bounds: dict[str, np.ndarray] = {}
        for dae in sorted(
            re.findall(re.escape(_URDF_PACKAGE) + r"(meshes/[^\"]+\.DAE)", urdf_text)
        ):
            if dae in mesh_bounds:
                continue
            obj_rel = dae[: -len(".DAE")] + ".obj"
            mesh_bounds[dae] = _convert(
                src / dae, tmp / obj_rel, decimate=dae not in collision_meshes
            )
        # The head is not used: fix its pan joint so that nothing in the robot is unactuated.
        urdf_text = urdf_text.replace(
            'name="head_pan" type="revolute"', 'name="head_pan" type="fixed"'
        )
        # Relative to the URDF: Drake resolves them against its directory, wherever it is.
        urdf_out = re.sub(re.escape(_URDF_PACKAGE) + r"(meshes/[^\"]+)\.DAE", r"\1.obj", urdf_text)
        (tmp / "baxter.urdf").write_text(urdf_out, encoding="utf-8")
        # The pedestal mesh hangs below `base`; its lowest point [m] must touch the floor.
        base_height = -float(mesh_bounds["meshes/base/pedestal_link_collision.DAE"][0, 2])
        files = {
            path.relative_to(tmp).as_posix(): _sha256(path)
            for path in sorted(tmp.rglob("*"))
            if path.is_file()
        }
        manifest = {
            "format": _CACHE_FORMAT,
            "source": str(src),
            "base_height": base_height,
            "effort_limits": _arm_effort_limits(urdf_text),
            "files": files,
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1), encoding="utf-8")
        _install(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _install(tmp: Path, target: Path) -> None:
    """Rename the built `tmp` to `target`; a whole cache already there (another process won
    the race) is kept, a broken one (or a file) is moved aside and removed."""
    for attempt in range(3):
        try:
            os.rename(tmp, target)
            return
        except OSError:
            if _read_manifest(target) is not None:
                return
        stale = target.with_name(f"{target.name}.stale-{os.getpid()}-{attempt}")
        try:
            os.rename(target, stale)
        except FileNotFoundError:  # another process moved it aside first
            continue
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            stale.unlink(missing_ok=True)
    os.rename(tmp, target)  # the last try: its OSError says why


def _collision_mesh_paths(urdf_text: str) -> set[str]:
    root = ET.fromstring(urdf_text)
    paths = set()
    for mesh in root.iterfind(".//collision/geometry/mesh"):
        paths.add(mesh.get("filename").removeprefix(_URDF_PACKAGE))
    return paths


def _arm_effort_limits(urdf_text: str) -> dict[str, float]:
    root = ET.fromstring(urdf_text)
    names = {n for side in SIDES for n in arm_joint_names(side)}
    return {
        j.get("name"): float(j.find("limit").get("effort"))
        for j in root.iterfind("joint")
        if j.get("name") in names
    }


def _convert(dae: Path, obj: Path, decimate: bool) -> np.ndarray:
    """Write one DAE mesh as OBJ; returns its axis-aligned bounds [m] (2 x 3)."""
    import fast_simplification
    import trimesh

    mesh = trimesh.load(dae, force="mesh")
    if not decimate:
        mesh = mesh.convex_hull  # Drake collides with a mesh's convex hull anyway
    elif len(mesh.faces) > _VISUAL_MAX_FACES:
        reduction = 1.0 - _VISUAL_MAX_FACES / len(mesh.faces)
        points, faces = fast_simplification.simplify(mesh.vertices, mesh.faces, reduction)
        mesh = trimesh.Trimesh(points, faces, process=False)
    obj.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(obj, file_type="obj", include_normals=False, include_texture=False)
    return np.asarray(mesh.bounds)


def add_baxter(plant, parser, kp: float, kd: float, gripper_kp: float, gripper_kd: float):
    """Add Baxter standing on the floor, with PD-controlled arms and grippers, before Finalize.

    Adds the 14 arm actuators the URDF lacks (its only transmissions are the grippers'),
    gives every actuator implicit PD gains (`kp` [N m/rad], `kd` [N m s/rad] for the arms,
    `gripper_kp` [N/m], `gripper_kd` [N s/m] for the fingers), disables gravity on the robot
    (it stands in for Baxter's own gravity compensation) and sets the neutral pose, fingers
    open, as the default. Returns the model instance.
    """
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains

    model = baxter_model()
    (baxter,) = parser.AddModels(str(model.urdf))
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName("base", baxter),
        RigidTransform([0.0, 0.0, model.base_height]),
    )
    plant.set_gravity_enabled(baxter, False)
    # The URDF's transmissions gave the fingers their actuators already.
    finger_gains = PdControllerGains(p=gripper_kp, d=gripper_kd)
    for i in range(plant.num_actuators()):
        plant.get_joint_actuator(JointActuatorIndex(i)).set_controller_gains(finger_gains)
    for side in SIDES:
        for name, q0 in zip(arm_joint_names(side), NEUTRAL_ARM_Q, strict=True):
            joint = plant.GetJointByName(name, baxter)
            joint.set_default_angle(q0)
            actuator = plant.AddJointActuator(name, joint, model.effort_limits[name])
            actuator.set_controller_gains(PdControllerGains(p=kp, d=kd))
        for name, sign in zip(finger_joint_names(side), (1.0, -1.0), strict=True):
            plant.GetJointByName(name, baxter).set_default_translation(sign * FINGER_OPEN)
    return baxter


def baxter_control_plant(side: str = "right"):
    """A Baxter-only plant for kinematics (no furniture, no scene graph), finalized.

    Like the `manipulation` package's controller plant: controllers and IK compute poses and
    Jacobians on it, never on the simulated station. Returns (plant, arm joint indices).
    """
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(time_step=0.0)
    add_baxter(plant, Parser(plant), kp=1.0, kd=1.0, gripper_kp=1.0, gripper_kd=1.0)
    plant.Finalize()
    joints = tuple(plant.GetJointByName(n).index() for n in arm_joint_names(side))
    return plant, joints


def reduced_urdf(active: tuple[str, ...], frozen: dict[str, float]) -> str:
    """The converted URDF with every joint not in `active` fixed, at `frozen[name]` or 0.

    A frozen revolute joint keeps its angle [rad] by rotating its origin about its axis; a
    frozen prismatic joint [m] by translating it. Transmissions and mimic tags of frozen
    joints are dropped. Walkouts use this to simulate one arm with nq = 7.
    """
    from pydrake.math import RollPitchYaw, RotationMatrix

    urdf = baxter_model().urdf
    root = ET.fromstring(urdf.read_text(encoding="utf-8"))
    for joint in root.iterfind("joint"):
        name, kind = joint.get("name"), joint.get("type")
        if name in active or kind == "fixed":
            continue
        value = frozen.get(name, 0.0)
        origin = joint.find("origin")
        if origin is None:
            origin = ET.SubElement(joint, "origin", rpy="0 0 0", xyz="0 0 0")
        axis = np.array([float(v) for v in (joint.find("axis").get("xyz").split())])
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
        R = RotationMatrix(RollPitchYaw(rpy))
        if kind == "prismatic":
            xyz = xyz + R.multiply(axis * value)
        else:
            R = R.multiply(RotationMatrix(_axis_angle(axis, value)))
        origin.set("rpy", " ".join(f"{v:.17g}" for v in RollPitchYaw(R).vector()))
        origin.set("xyz", " ".join(f"{v:.17g}" for v in xyz))
        joint.set("type", "fixed")
        for tag in ("mimic", "limit", "axis", "dynamics"):
            for element in joint.findall(tag):
                joint.remove(element)
    for transmission in root.findall("transmission"):
        if transmission.find("joint").get("name") not in active:
            root.remove(transmission)
    for mesh in root.iterfind(".//mesh"):  # a URDF parsed from a string needs absolute URIs
        mesh.set("filename", (urdf.parent / mesh.get("filename")).as_uri())
    return ET.tostring(root, encoding="unicode")


def _axis_angle(axis: np.ndarray, angle: float):
    from pydrake.common.eigen_geometry import AngleAxis

    return AngleAxis(angle, axis / np.linalg.norm(axis))


def filter_robot_collisions(plant, scene_graph, baxter, body: bool = True) -> None:
    """Filter Baxter's self-collisions that its coarse geometry gets wrong (after Finalize).

    Drake already filters bodies joined by a joint. We also filter all pairs within one arm
    and its gripper, each arm against the torso, pedestal and head geometry, and the
    pairs that touch at the zero or the neutral pose, so an arm still collides with the head,
    the other arm and everything that is not the robot. With `body` False, the arms keep
    colliding with the torso, pedestal and head geometry (a conservative check for sampled
    configurations).
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    context = plant.CreateDefaultContext()
    robot_geometries = set()
    for index in plant.GetBodyIndices(baxter):
        robot_geometries.update(plant.GetCollisionGeometriesForBody(plant.get_body(index)))
    pairs = set()
    sg_context = scene_graph.CreateDefaultContext()
    for q_arm in (np.zeros(7), np.array(NEUTRAL_ARM_Q)):
        for side in SIDES:
            for name, q in zip(arm_joint_names(side), q_arm, strict=True):
                if plant.HasJointNamed(name, baxter) and plant.GetJointByName(name).num_positions():
                    plant.GetJointByName(name, baxter).set_angle(context, q)
        scene_graph.get_source_pose_port(plant.get_source_id()).FixValue(
            sg_context, plant.get_geometry_pose_output_port().Eval(context)
        )
        query = scene_graph.get_query_output_port().Eval(sg_context)
        for pair in query.ComputePointPairPenetration():
            if pair.id_A in robot_geometries and pair.id_B in robot_geometries:
                pairs.add((pair.id_A, pair.id_B))
    manager = scene_graph.collision_filter_manager()
    for side in SIDES:
        # One arm's links cannot meet each other within the joint limits, but its coarse
        # collision cylinders do (the forearm and the upper arm from e1 ≈ 2.0 rad of its
        # 2.618). Filter within each arm and its gripper; arm-torso and arm-arm contact stay.
        prefixes = (f"{side}_", f"{side[0]}_gripper_")
        ids = [
            g
            for i in plant.GetBodyIndices(baxter)
            if plant.get_body(i).name().startswith(prefixes)
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(i))
        ]
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(ids)))
        if not body:
            continue
        # Drake collides with a mesh's convex hull, and the hulls of the torso and the
        # pedestal fill the space in front of the chest where the arms really pass; the
        # head's collision cylinders (MoveIt's) reach well beyond the head.
        body = [
            g
            for name in (
                "torso",
                "pedestal",
                "head",
                "collision_head_link_1",
                "collision_head_link_2",
            )
            for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, baxter))
        ]
        manager.Apply(
            CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ids), GeometrySet(body))
        )
    for a, b in pairs:
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(a), GeometrySet(b)))
