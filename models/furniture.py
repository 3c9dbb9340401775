"""Furniture models: specs from YAML, connection-site names, and loading into a plant.

A piece is two files in one directory, ``<name>.sdf`` and ``<name>.yaml``; the shipped pieces
(``ccb/models/furniture``) come first on the search path, then ``--furniture-path`` and
``CCB_FURNITURE_PATH`` (`furniture_dirs`). The format is documented in
``models/furniture/FORMAT.md``. The SDFormat file holds one nested model per
part, so Drake names the part instances ``<name>::<part>`` (``swivel_chair::column``). Each
part is a single free link whose frame sits at the part's lowest point when it rests upright
(so a placement on a table sets only x, y and yaw). Its SDFormat frames are its connection
sites and, for a graspable part, ``grasp``: the pose an arm's gripper frame (its robot
description's) takes to grasp it (z toward the fingertips, world-down at rest; y along the
finger motion). The YAML
beside the SDF holds what SDFormat cannot: which parts are fixed jigs, the placement
footprints, the interchangeable parts and the connections. A `FurnitureSpec` carries the
SDFormat text itself, so a worker (local or Dask) builds the piece from the spec alone.

Site names follow the IKEA furniture environment, ``"<A>-<B>,<angles>,conn_site<N>"``, with
the angles [deg] allowed about the site z axis (none = any). SDFormat names cannot hold commas,
so each comma is written ``__`` and the angles are joined by ``_``. Two connected parts have
coincident site frames: same origin, same z axis (the connection axis), y axes equal up to one
allowed rotation about z.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import stat
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from ccb.checks import is_real
from ccb.errors import ModelError
from ccb.io import load_yaml, read_bounded

FURNITURE_PATH_VAR = "CCB_FURNITURE_PATH"
SHIPPED_DIR = Path(__file__).resolve().parent / "furniture"
MAX_SDF_BYTES = 16 << 20  # [bytes] primitives take a few KB; meshes are separate files
GRASP_FRAME = "grasp"
PACKAGE = "ccb"
WORK_TABLE_HEIGHT = 0.76  # [m] the work table's upper surface above its feet
WORK_TABLE_SIZE = (0.8, 1.8)  # [m] x, y of the top: Baxter's table

_NAME = re.compile(r"[A-Za-z0-9]+(?:_[A-Za-z0-9]+)*")  # no '-', ',' or '__'
_ACTION = re.compile(r"[a-z][a-z0-9]*(?:[-_][a-z0-9]+)*")  # a basis action, a PDDL name
_YAML_KEYS = {"name", "parts", "interchangeable", "connections"}
_PART_KEYS = {"name", "fixed", "footprint_radius", "rest_height", "grip_width"}
# (key, low, high, default) of a part's lengths [m]: within the station's size.
_PART_NUMBERS = (
    ("footprint_radius", 0.0, 2.0, None),
    ("rest_height", 0.0, 1.0, 0.0),
    ("grip_width", 0.0, 0.1, 0.0),
)
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")
_INDEX = re.compile(r"conn_site(0|[1-9]\d*)")
_SDF_SITE = re.compile(r"(.+?)__((?:-?\d+(?:\.\d+)?(?:_-?\d+(?:\.\d+)?)*)?)__(conn_site\d+)")


@dataclass(frozen=True)
class SiteName:
    """A decoded connection-site name.

    part: this part; other: the part it connects to; angles: allowed rotations about the site
    z axis [deg], empty for any rotation; index: the IKEA site number N.
    """

    part: str
    other: str
    angles: tuple[float, ...]
    index: int

    @property
    def ikea(self) -> str:
        """The IKEA form, e.g. ``column-base,0,90,180,270,conn_site1``."""
        angles = [f"{a:g}" for a in self.angles] or [""]
        return ",".join([f"{self.part}-{self.other}", *angles, f"conn_site{self.index}"])

    @property
    def sdf(self) -> str:
        """The SDFormat frame name, e.g. ``column-base__0_90_180_270__conn_site1``."""
        return encode_site_name(self.ikea)


_IKEA_FORM = "'<part>-<other>,<angles>,conn_site<N>' (e.g. 'leg0-top,,conn_site1')"
_SDF_FORM = "'<part>-<other>__<angles>__conn_site<N>' (e.g. 'leg0-top____conn_site1')"


def _site_name(original: str, form: str, pair: str, angles: list[str], site: str) -> SiteName:
    """Builds a SiteName from its fields; raises ModelError naming `original` if malformed."""
    names = pair.split("-")
    index = _INDEX.fullmatch(site)
    if (
        len(names) != 2
        or not all(_NAME.fullmatch(n) for n in names)
        or names[0] == names[1]
        or not all(_NUMBER.fullmatch(a) for a in angles)
        or index is None
    ):
        raise ModelError(f"malformed connection-site name '{original}'; expected {form}")
    return SiteName(names[0], names[1], tuple(float(a) for a in angles), int(index[1]))


def _parse_ikea(ikea: str) -> SiteName:
    fields = ikea.split(",")
    angles = [] if fields[1:-1] == [""] else fields[1:-1]
    if len(fields) < 3 or "" in angles:
        raise ModelError(f"malformed connection-site name '{ikea}'; expected {_IKEA_FORM}")
    return _site_name(ikea, _IKEA_FORM, fields[0], angles, fields[-1])


def encode_site_name(ikea: str) -> str:
    """IKEA site name -> SDFormat frame name: each ',' -> '__', the angles joined by '_'.

    ``column-base,0,90,180,270,conn_site1`` -> ``column-base__0_90_180_270__conn_site1``;
    ``leg0-top,,conn_site1`` -> ``leg0-top____conn_site1``. Raises ModelError if malformed.
    """
    _parse_ikea(ikea)
    fields = ikea.split(",")
    return f"{fields[0]}__{'_'.join(a for a in fields[1:-1] if a)}__{fields[-1]}"


def decode_site_name(sdf: str) -> SiteName:
    """SDFormat frame name -> SiteName (the inverse of `encode_site_name`).

    Raises ModelError if `sdf` is not ``<part>-<other>__<angles>__conn_site<N>``.
    """
    m = _SDF_SITE.fullmatch(sdf)
    if m is None:
        raise ModelError(f"malformed connection-site name '{sdf}'; expected {_SDF_FORM}")
    return _site_name(sdf, _SDF_FORM, m[1], [a for a in m[2].split("_") if a], m[3])


@dataclass(frozen=True)
class PartSpec:
    """One furniture part.

    fixed: a jig part the station welds to the work table (it needs no grasp frame);
    footprint_radius: [m] horizontal circle about the part frame that placements keep apart;
    rest_height: [m] height of the part frame above the table surface when resting upright;
    grip_width: [m] the width the fingers pinch at the grasp frame (free parts).
    """

    name: str
    fixed: bool
    footprint_radius: float
    rest_height: float = 0.0
    grip_width: float = 0.0


@dataclass(frozen=True)
class ConnectionSpec:
    """One connect action: the held `part` goes onto `target` by `action`, a connect action
    of the basis (insert or screw in the shipped one; the planner checks it).

    When connected, the frame `part_site` of the part coincides with the frame `target_site` of
    the target (up to one of `angles` about their common z axis).
    """

    part: str
    target: str
    action: str
    part_site: str
    target_site: str

    @property
    def angles(self) -> tuple[float, ...]:
        """Allowed rotations about the site z axis [deg]; empty means any rotation."""
        return decode_site_name(self.part_site).angles


@dataclass(frozen=True)
class FurnitureSpec:
    """A piece: its SDFormat text, parts and connections, and the YAML file it came from."""

    name: str
    sdf: str = field(repr=False)  # the SDFormat text, relative URIs made absolute
    parts: tuple[PartSpec, ...]
    connections: tuple[ConnectionSpec, ...]
    # Groups of identical free parts (the table's legs), labelled at placement nearest the
    # first jig first, so a plan that takes them in name order never carries one of them
    # over another still standing.
    interchangeable: tuple[tuple[str, ...], ...] = ()
    source: str = field(default="", compare=False)  # the YAML path, for messages

    @property
    def fingerprint(self) -> str:
        """sha256 of everything that defines the piece (not `source`): run logs carry it, so
        a run never resumes on an edited piece."""
        data = {**asdict(self), "source": None}
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def actions(self) -> tuple[str, ...]:
        """The connect actions the piece uses, in order of first use."""
        return tuple(dict.fromkeys(c.action for c in self.connections))

    def part(self, name: str) -> PartSpec:
        """The part called `name`; raises ModelError if there is none."""
        for p in self.parts:
            if p.name == name:
                return p
        names = ", ".join(p.name for p in self.parts)
        raise ModelError(f"furniture '{self.name}' has no part '{name}'; its parts are: {names}")

    @property
    def free_parts(self) -> tuple[PartSpec, ...]:
        """The graspable parts, in YAML order."""
        return tuple(p for p in self.parts if not p.fixed)

    @property
    def fixed_parts(self) -> tuple[PartSpec, ...]:
        """The jig parts the station welds, in YAML order."""
        return tuple(p for p in self.parts if p.fixed)

    def instance_name(self, part: str) -> str:
        """The Drake model-instance name of `part`, e.g. ``swivel_chair::column``."""
        return f"{self.name}::{self.part(part).name}"


def package_map_dir() -> Path:
    """The models folder, which holds package.xml of the ``ccb`` package."""
    return Path(__file__).resolve().parent


def _as_part(raw, furniture: str) -> PartSpec:
    where = f"a part entry of '{furniture}'"
    if not isinstance(raw, dict):
        raise ModelError(f"{where} is not a mapping: {str(raw)[:80]!r}")
    unknown = sorted(set(raw) - _PART_KEYS, key=str)
    if unknown:
        raise ModelError(f"{where} has unknown keys: {', '.join(map(str, unknown))}")
    if "name" not in raw or not isinstance(raw["name"], str):
        raise ModelError(f"{where} needs a 'name'")
    where = f"part '{raw['name']}' of '{furniture}'"
    if not isinstance(raw.get("fixed"), bool):
        raise ModelError(f"{where} needs 'fixed': true or false")
    numbers = {}
    for key, low, high, default in _PART_NUMBERS:
        value = raw.get(key, default)
        if value is None or not is_real(value) or not math.isfinite(value):
            raise ModelError(f"{where} needs a finite number {key} [m], not {value!r}")
        if not low <= value <= high:
            raise ModelError(f"{where} needs {key} in [{low:g}, {high:g}] m, not {value!r}")
        numbers[key] = float(value)
    part = PartSpec(name=raw["name"], fixed=raw["fixed"], **numbers)
    if part.footprint_radius <= 0:
        raise ModelError(f"{where} needs a positive footprint_radius")
    if not part.fixed and not 0.0065 <= part.grip_width <= 0.048:
        raise ModelError(f"{where} needs a grip_width within the finger gap, 6.5 to 48 mm")
    return part


def _as_connection(raw, spec_parts: dict[str, PartSpec], furniture: str) -> ConnectionSpec:
    keys = ("part", "target", "action", "part_site", "target_site")
    if isinstance(raw, dict) and (unknown := sorted(set(raw) - set(keys), key=str)):
        keys_text = ", ".join(map(str, unknown))
        raise ModelError(f"a connection of '{furniture}' has unknown keys: {keys_text}")
    try:
        c = ConnectionSpec(**{k: str(raw[k]) for k in keys})
    except (KeyError, TypeError) as e:
        raise ModelError(
            f"furniture '{furniture}' has a malformed connection {raw!r} ({e})"
        ) from None
    where = f"connection {c.part} -> {c.target} of '{furniture}'"
    for name in (c.part, c.target):
        if name not in spec_parts:
            raise ModelError(f"{where} names the unknown part '{name}'")
    if not _ACTION.fullmatch(c.action):
        raise ModelError(f"{where} has the malformed action name '{c.action}'")
    if spec_parts[c.part].fixed:
        raise ModelError(f"{where} moves the fixed part '{c.part}'")
    ps, ts = decode_site_name(c.part_site), decode_site_name(c.target_site)
    if (ps.part, ps.other) != (c.part, c.target) or (ts.part, ts.other) != (c.target, c.part):
        raise ModelError(f"{where} has sites '{c.part_site}', '{c.target_site}' of other parts")
    if ps.angles != ts.angles:
        raise ModelError(f"{where} has sites whose allowed angles differ")
    return c


def furniture_dirs(path: Iterable[str | os.PathLike] = ()) -> tuple[Path, ...]:
    """The directories searched for pieces, in order: the shipped pieces, then `path` (the
    CLI's ``--furniture-path``), then the entries of ``CCB_FURNITURE_PATH`` (colon-separated;
    empty entries are skipped). Each must be a directory; a directory named twice counts once."""
    if isinstance(path, str | os.PathLike):
        raise ModelError(f"the furniture path must be a list of directories, not {path!r}")
    env = [(e, FURNITURE_PATH_VAR) for e in os.environ.get(FURNITURE_PATH_VAR, "").split(":")]
    dirs, seen = [], set()
    for entry, where in [(SHIPPED_DIR, None), *((d, "--furniture-path") for d in path), *env]:
        if isinstance(entry, str) and not entry.strip():
            continue
        if not isinstance(entry, str | os.PathLike):
            raise ModelError(f"a furniture directory is a path, not {entry!r}")
        directory = Path(entry).expanduser()
        if not directory.is_dir():
            raise ModelError(f"the furniture directory '{entry}' ({where}) is not a directory")
        key = directory.resolve()
        if key not in seen:
            seen.add(key)
            dirs.append(directory)
    return tuple(dirs)


def furniture_files(path: Iterable[str | os.PathLike] = ()) -> dict[str, Path]:
    """Piece name -> its YAML file, for every ``<name>.yaml`` with a ``<name>.sdf`` beside
    it in `furniture_dirs(path)`. A name found in two directories is a ModelError: a piece
    is never silently shadowed."""
    found: dict[str, Path] = {}
    for directory in furniture_dirs(path):
        for yaml_path in sorted(directory.glob("*.yaml")):
            name = yaml_path.stem  # a broken link or a directory is named when it is loaded
            if not os.path.lexists(yaml_path.with_suffix(".sdf")) or not _NAME.fullmatch(name):
                continue
            if name in found:
                raise ModelError(
                    f"the furniture '{name}' is in both {found[name].parent} and {directory}; "
                    "rename one"
                )
            found[name] = yaml_path
    return found


def furniture_names(path: Iterable[str | os.PathLike] = ()) -> tuple[str, ...]:
    """The pieces `load_furniture` finds on `path` (see `furniture_dirs`), shipped first."""
    return tuple(furniture_files(path))


def load_furniture(name: str, path: Iterable[str | os.PathLike] = ()) -> FurnitureSpec:
    """The validated spec of the piece `name`: ``<name>.yaml`` and ``<name>.sdf`` from the
    first of `furniture_dirs(path)` that holds them. Cached per file version, so an edited
    file is read again."""
    if not isinstance(name, str):
        raise ModelError(f"a furniture is named by a string, not {name!r}")
    if path is None:
        raise ModelError("the furniture path must be a list of directories, not None")
    files = furniture_files(path)
    if name not in files:
        raise ModelError(f"unknown furniture '{name}'; choose one of: {', '.join(files)}")
    yaml_path = files[name]
    sdf_path = yaml_path.with_suffix(".sdf")
    return _load(yaml_path, sdf_path, _version(yaml_path), _version(sdf_path))


def _version(path: Path) -> tuple[int, int, int]:
    try:
        st = path.stat()
    except OSError as e:  # a dangling or looping link
        raise ModelError(f"cannot read the furniture file '{path}': {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ModelError(f"the furniture file '{path}' is not a regular file")
    return st.st_ino, st.st_size, st.st_mtime_ns


@functools.lru_cache(maxsize=64)
def _load(yaml_path: Path, sdf_path: Path, *_versions) -> FurnitureSpec:
    name = yaml_path.stem
    raw = load_yaml(yaml_path, ModelError, f"the furniture metadata '{yaml_path}'")
    if not isinstance(raw, dict):
        raise ModelError(f"the furniture metadata '{yaml_path}' must be a mapping")
    unknown = sorted(set(raw) - _YAML_KEYS, key=str)
    if unknown:
        keys = ", ".join(map(str, unknown))
        raise ModelError(f"the furniture metadata '{yaml_path}' has unknown keys: {keys}")
    if raw.get("name", name) != name:
        raise ModelError(f"the furniture metadata '{yaml_path}' must be named '{name}'")
    try:
        parts = tuple(_as_part(p, name) for p in raw["parts"])
        raw_connections = raw.get("connections") or []
        interchangeable = tuple(tuple(str(n) for n in g) for g in raw.get("interchangeable", []))
    except (KeyError, TypeError, AttributeError) as e:
        raise ModelError(f"cannot read furniture metadata '{yaml_path}' ({e})") from None
    by_name = {p.name: p for p in parts}
    if not parts:
        raise ModelError(f"the furniture '{name}' in '{yaml_path}' has no parts")
    if len(by_name) != len(parts):
        raise ModelError(f"the parts of '{name}' in '{yaml_path}' must have unique names")
    connections = tuple(_as_connection(c, by_name, name) for c in raw_connections)
    grouped = [n for group in interchangeable for n in group]
    if len(set(grouped)) != len(grouped):
        raise ModelError(f"the interchangeable groups of '{name}' must not share a part")
    for group in interchangeable:
        if len(set(group)) != len(group) or not all(
            n in by_name and not by_name[n].fixed for n in group
        ):
            raise ModelError(f"an interchangeable group of '{name}' must name distinct free parts")
        if len({replace(by_name[n], name="") for n in group}) != 1:
            raise ModelError(f"the interchangeable parts {list(group)} of '{name}' differ")
    sdf, frames = _read_sdf(sdf_path, name)
    for model in frames:
        if model not in by_name:
            raise ModelError(f"the nested model '{model}' of {sdf_path} is no part of '{name}'")
    for p in parts:
        if p.name not in frames:
            raise ModelError(f"part '{p.name}' of '{name}' has no nested model in {sdf_path}")
        if not p.fixed and GRASP_FRAME not in frames[p.name]:
            raise ModelError(f"free part '{p.name}' of '{name}' has no '{GRASP_FRAME}' frame")
    for c in connections:
        for part, site in ((c.part, c.part_site), (c.target, c.target_site)):
            if site not in frames[part]:
                raise ModelError(f"part '{part}' of '{name}' has no site frame '{site}'")
    spec = FurnitureSpec(name, sdf, parts, connections, interchangeable, str(yaml_path))
    _check_with_drake(spec, sdf_path)
    return spec


def _check_with_drake(spec: FurnitureSpec, sdf_path: Path) -> None:
    """Raise ModelError unless Drake parses the piece, each part one body: what only Drake
    refuses (a bad pose, a missing mesh, a frame attached to nothing) is found here, when
    the piece loads, not in the middle of a station build."""
    plant = MultibodyPlant(0.0)
    try:
        instances = add_furniture(plant, make_parser(plant), spec)
    except RuntimeError as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise ModelError(f"Drake cannot load {sdf_path}: {first}") from None
    for part, instance in instances.items():
        if len(plant.GetBodyIndices(instance)) != 1:
            raise ModelError(f"part '{part}' of '{spec.name}' must be one link in {sdf_path}")


def _read_sdf(path: Path, name: str) -> tuple[str, dict[str, set[str]]]:
    """The SDFormat text of piece `name`, with each relative URI made absolute (the text is
    parsed from a string, in workers too), and its nested model name -> frame names."""
    try:
        text = read_bounded(path, MAX_SDF_BYTES).decode("utf-8")
        root = ET.fromstring(text)
    except (OSError, UnicodeDecodeError, ET.ParseError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else e
        raise ModelError(f"cannot read the furniture model '{path}': {why}") from None
    top = root.find("model")
    if top is None or top.get("name") != name:
        raise ModelError(f"the furniture model '{path}' needs one top-level <model name='{name}'>")
    relative = [u for u in root.iter("uri") if u.text and "://" not in u.text.strip()]
    for uri in relative:
        target = path.parent.resolve() / uri.text.strip()
        if not target.is_file():
            raise ModelError(f"the furniture model '{path}' names a missing file '{target}'")
        uri.text = target.as_uri()
    if relative:
        ET.register_namespace("drake", "http://drake.mit.edu")
        text = ET.tostring(root, encoding="unicode")
    frames = {
        m.get("name"): {f.get("name") for f in m.findall("frame")} for m in top.findall("model")
    }
    return text, frames


def site_in_gripper(plant: MultibodyPlant, part: ModelInstanceIndex, site: str) -> RigidTransform:
    """X_GF: the site frame F of the part `part` (its model instance in `plant`) in the
    gripper frame G, when the part is held at its grasp frame (G coincides with it)."""
    X_PG = plant.GetFrameByName(GRASP_FRAME, part).GetFixedPoseInBodyFrame()
    X_PF = plant.GetFrameByName(site, part).GetFixedPoseInBodyFrame()
    return X_PG.InvertAndCompose(X_PF)


_TABLE_CONTACT = (
    "<drake:proximity_properties><drake:rigid_hydroelastic/><drake:mu_static>0.8"
    "</drake:mu_static><drake:mu_dynamic>0.7</drake:mu_dynamic></drake:proximity_properties>"
)


def work_table_sdf(size=WORK_TABLE_SIZE, height: float = WORK_TABLE_HEIGHT) -> str:
    """SDFormat text of the work table: a top of `size` (x, y) [m], 0.04 m thick, on four
    0.05 m legs down to the floor `height` [m] below its surface; the model frame is at the
    centre of the top's upper surface (z = 0). Not static: the station welds it."""
    sx, sy = (float(v) for v in size)
    leg = max(float(height) - 0.04, 0.01)  # [m]

    def box(name: str, xyz, dims, rgba: str) -> str:
        pose = f"<pose>{xyz[0]:g} {xyz[1]:g} {xyz[2]:g} 0 0 0</pose>"
        geometry = (
            f"<geometry><box><size>{dims[0]:g} {dims[1]:g} {dims[2]:g}</size></box></geometry>"
        )
        return (
            f'<collision name="{name}_collision">{pose}{geometry}{_TABLE_CONTACT}</collision>'
            f'<visual name="{name}_visual">{pose}{geometry}'
            f"<material><diffuse>{rgba}</diffuse></material></visual>"
        )

    shapes = [box("top", (0, 0, -0.02), (sx, sy, 0.04), "0.72 0.62 0.48 1")]
    corners = ((1, 1), (-1, 1), (-1, -1), (1, -1))
    for i, (a, b) in enumerate(corners):
        xyz = (a * (sx / 2 - 0.05), b * (sy / 2 - 0.05), -0.04 - leg / 2)
        shapes.append(box(f"leg{i}", xyz, (0.05, 0.05, leg), "0.55 0.55 0.57 1"))
    return (
        '<?xml version="1.0"?><sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
        '<model name="work_table"><link name="work_table"><inertial><pose>0 0 -0.08 0 0 0</pose>'
        "<mass>27.36</mass><inertia><ixx>4.78751</ixx><ixy>0</ixy><ixz>0</ixz><iyy>2.47391"
        f"</iyy><iyz>0</iyz><izz>5.8314</izz></inertia></inertial>{''.join(shapes)}"
        "</link></model></sdf>"
    )


def make_parser(plant: MultibodyPlant) -> Parser:
    """A Parser for `plant` whose package map resolves ``package://ccb/...``."""
    parser = Parser(plant)
    if not parser.package_map().Contains(PACKAGE):
        parser.package_map().Add(PACKAGE, str(package_map_dir()))
    return parser


def add_furniture(
    plant: MultibodyPlant, parser: Parser, spec: FurnitureSpec
) -> dict[str, ModelInstanceIndex]:
    """Adds the furniture's parts to `plant` (before Finalize); returns part -> model instance.

    The parts are free bodies at the SDFormat's default layout (a row along y, resting on
    z = 0 of the world); the caller sets their poses.
    """
    instances = parser.AddModelsFromString(spec.sdf, "sdf")
    by_part = {}
    for instance in instances:
        scoped = plant.GetModelInstanceName(instance)
        if scoped == spec.name:
            continue
        owner, _, part = scoped.partition("::")
        if owner != spec.name or "::" in part or part in by_part:
            raise ModelError(f"the model '{scoped}' of '{spec.name}' is no part of it")
        by_part[part] = instance
    missing = [p.name for p in spec.parts if p.name not in by_part]
    if missing:
        raise ModelError(f"the model of '{spec.name}' lacks the parts: {', '.join(missing)}")
    return {p.name: by_part[p.name] for p in spec.parts}


def part_sdf(spec: FurnitureSpec, part: str) -> str:
    """A standalone SDFormat string of one part's nested model, at the identity pose.

    Walkouts load only the parts they need (the held part and its target), not the whole
    furniture; the model keeps the part's name, so its frames are named as in the station.
    """
    spec.part(part)
    ET.register_namespace("drake", "http://drake.mit.edu")
    root = ET.fromstring(spec.sdf)
    for model in root.iter("model"):
        if model.get("name") == part and model is not root.find("model"):
            for pose in model.findall("pose"):
                model.remove(pose)
            sdf = ET.Element("sdf", version=root.get("version", "1.9"))
            sdf.append(model)
            return ET.tostring(sdf, encoding="unicode")
    raise ModelError(f"the model of '{spec.name}' has no nested model {part!r}")
