"""Furniture models: specs from YAML, connection-site names, and loading into a plant.

Each furniture is one SDFormat file (``furniture/<name>.sdf``) holding one nested model per
part, so Drake names the part instances ``<name>::<part>`` (``swivel_chair::column``). Each
part is a single free link whose frame sits at the part's lowest point when it rests upright
(so a placement on a table sets only x, y and yaw). Its SDFormat frames are its connection
sites and, for a graspable part, ``grasp``: the pose the gripper frame ``right_gripper`` takes
to grasp it (z toward the fingertips, world-down at rest; y along the finger motion). The YAML
beside the SDF holds what SDFormat cannot: which parts are fixed jigs, the placement
footprints and the connections.

Site names follow the IKEA furniture environment, ``"<A>-<B>,<angles>,conn_site<N>"``, with
the angles [deg] allowed about the site z axis (none = any). SDFormat names cannot hold commas,
so each comma is written ``__`` and the angles are joined by ``_``. Two connected parts have
coincident site frames: same origin, same z axis (the connection axis), y axes equal up to one
allowed rotation about z.
"""

from __future__ import annotations

import functools
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from ccb.errors import ModelError
from ccb.io import load_yaml

FURNITURE_NAMES = ("swivel_chair", "table")
ACTIONS = ("insert", "screw")
GRASP_FRAME = "grasp"
PACKAGE = "ccb"
WORK_TABLE_URL = "package://ccb/scene/work_table.sdf"
WORK_TABLE_HEIGHT = 0.76  # [m] the work table's upper surface above its feet

_NAME = re.compile(r"[A-Za-z0-9]+(?:_[A-Za-z0-9]+)*")  # no '-', ',' or '__'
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
    """One connect action: the held `part` goes onto `target` by `action` (insert or screw).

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
    """A furniture: its SDFormat URL (``package://ccb/...``), parts and connections."""

    name: str
    sdf_url: str
    parts: tuple[PartSpec, ...]
    connections: tuple[ConnectionSpec, ...]
    # Groups of identical free parts (the table's legs), labelled at placement nearest the
    # first jig first, so a plan that takes them in name order never carries one of them
    # over another still standing.
    interchangeable: tuple[tuple[str, ...], ...] = ()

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


def url_to_path(url: str) -> Path:
    """Resolves a ``package://ccb/...`` URL to a file path in the models folder."""
    prefix = f"package://{PACKAGE}/"
    if not url.startswith(prefix):
        raise ModelError(f"model URL '{url}' is not a '{prefix}...' URL")
    return package_map_dir() / url[len(prefix) :]


def _sdf_frames(path: Path) -> dict[str, set[str]]:
    """Nested model name -> its frame names, read from the furniture SDFormat file."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise ModelError(f"cannot read furniture model '{path}': {e}") from None
    top = root.find("model")
    if top is None:
        raise ModelError(f"furniture model '{path}' has no top-level <model>")
    return {
        m.get("name"): {f.get("name") for f in m.findall("frame")} for m in top.findall("model")
    }


def _as_part(raw: dict, furniture: str) -> PartSpec:
    try:
        if not isinstance(raw["fixed"], bool):
            raise ValueError("'fixed' must be true or false")
        part = PartSpec(
            name=str(raw["name"]),
            fixed=raw["fixed"],
            footprint_radius=float(raw["footprint_radius"]),
            rest_height=float(raw.get("rest_height", 0.0)),
            grip_width=float(raw.get("grip_width", 0.0)),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ModelError(
            f"furniture '{furniture}' has a malformed part entry {raw!r} ({e})"
        ) from None
    if part.footprint_radius <= 0:
        raise ModelError(f"part '{part.name}' of '{furniture}' needs a positive footprint_radius")
    if not part.fixed and not 0.0065 <= part.grip_width <= 0.048:
        raise ModelError(
            f"part '{part.name}' of '{furniture}' needs a grip_width within the finger gap, "
            "6.5 to 48 mm"
        )
    return part


def _as_connection(raw: dict, spec_parts: dict[str, PartSpec], furniture: str) -> ConnectionSpec:
    keys = ("part", "target", "action", "part_site", "target_site")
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
    if c.action not in ACTIONS:
        raise ModelError(f"{where} has action '{c.action}'; choose one of: {', '.join(ACTIONS)}")
    if spec_parts[c.part].fixed:
        raise ModelError(f"{where} moves the fixed part '{c.part}'")
    ps, ts = decode_site_name(c.part_site), decode_site_name(c.target_site)
    if (ps.part, ps.other) != (c.part, c.target) or (ts.part, ts.other) != (c.target, c.part):
        raise ModelError(f"{where} has sites '{c.part_site}', '{c.target_site}' of other parts")
    if ps.angles != ts.angles:
        raise ModelError(f"{where} has sites whose allowed angles differ")
    return c


@functools.cache
def load_furniture(name: str) -> FurnitureSpec:
    """Loads and validates ``furniture/<name>.yaml`` and the frames of its SDFormat file."""
    if name not in FURNITURE_NAMES:
        raise ModelError(f"unknown furniture '{name}'; choose one of: {', '.join(FURNITURE_NAMES)}")
    path = package_map_dir() / "furniture" / f"{name}.yaml"
    raw = load_yaml(path, ModelError, f"the furniture metadata '{path}'")
    try:
        parts = tuple(_as_part(p, name) for p in raw["parts"])
        sdf_url = str(raw["sdf"])
        raw_connections = raw.get("connections") or []
        interchangeable = tuple(tuple(str(n) for n in g) for g in raw.get("interchangeable", []))
    except (KeyError, TypeError, AttributeError) as e:
        raise ModelError(f"cannot read furniture metadata '{path}' ({e})") from None
    by_name = {p.name: p for p in parts}
    if len(by_name) != len(parts) or raw.get("name") != name:
        raise ModelError(f"furniture metadata '{path}' must be named '{name}' with unique parts")
    connections = tuple(_as_connection(c, by_name, name) for c in raw_connections)
    for group in interchangeable:
        if len(set(group)) != len(group) or not all(
            n in by_name and not by_name[n].fixed for n in group
        ):
            raise ModelError(f"an interchangeable group of '{name}' must name distinct free parts")
        if len({replace(by_name[n], name="") for n in group}) != 1:
            raise ModelError(f"the interchangeable parts {list(group)} of '{name}' differ")
    spec = FurnitureSpec(name, sdf_url, parts, connections, interchangeable)

    frames = _sdf_frames(url_to_path(sdf_url))
    for p in parts:
        if p.name not in frames:
            raise ModelError(f"part '{p.name}' of '{name}' has no nested model in {sdf_url}")
        if not p.fixed and GRASP_FRAME not in frames[p.name]:
            raise ModelError(f"free part '{p.name}' of '{name}' has no '{GRASP_FRAME}' frame")
    for c in connections:
        for part, site in ((c.part, c.part_site), (c.target, c.target_site)):
            if site not in frames[part]:
                raise ModelError(f"part '{part}' of '{name}' has no site frame '{site}'")
    return spec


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
    instances = parser.AddModels(url=spec.sdf_url)
    by_part = {}
    for instance in instances:
        scoped = plant.GetModelInstanceName(instance)
        if "::" in scoped:
            by_part[scoped.rsplit("::", 1)[1]] = instance
    missing = [p.name for p in spec.parts if p.name not in by_part]
    if missing:
        raise ModelError(f"{spec.sdf_url} lacks the parts: {', '.join(missing)}")
    return {p.name: by_part[p.name] for p in spec.parts}


def part_sdf(spec: FurnitureSpec, part: str) -> str:
    """A standalone SDFormat string of one part's nested model, at the identity pose.

    Walkouts load only the parts they need (the held part and its target), not the whole
    furniture; the model keeps the part's name, so its frames are named as in the station.
    """
    spec.part(part)
    ET.register_namespace("drake", "http://drake.mit.edu")
    root = ET.parse(url_to_path(spec.sdf_url)).getroot()
    for model in root.iter("model"):
        if model.get("name") == part and model is not root.find("model"):
            for pose in model.findall("pose"):
                model.remove(pose)
            sdf = ET.Element("sdf", version=root.get("version", "1.9"))
            sdf.append(model)
            return ET.tostring(sdf, encoding="unicode")
    raise ModelError(f"{spec.sdf_url} has no nested model {part!r}")
