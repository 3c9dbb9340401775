"""Robot models made loadable by Drake: every mesh converted to OBJ, once, into a cache.

example-robot-data ships Collada (``.dae``) and STL meshes, which Drake cannot collide with
(a SceneGraph build fails) and drops as visuals. At first use we convert every mesh a URDF
names to OBJ (visuals decimated, so that a Meshcat recording stays small; collision meshes as
their convex hull, which is what Drake collides with anyway), rewrite the URDF to point at
them by paths relative to it (so the cache names none of its own location), and keep both in
a cache directory. The cache is built in a temporary directory and renamed into place, so
concurrent first uses never see a half-written cache, and it is rebuilt whenever its manifest
is missing, malformed or does not match the SHA-256 of every file. The manifest also keeps
each joint's effort limit [N m or N], which Drake's parser reads only with a transmission.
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

from ccb.checks import is_finite
from ccb.errors import ModelError

_CACHE_FORMAT = 7  # bump when the conversion or the manifest below changes
_VISUAL_MAX_FACES = 1500  # per visual mesh, after decimation
_ERD = "package://example-robot-data/"


@dataclass(frozen=True)
class ConvertedModel:
    """A URDF whose meshes Drake reads, and the effort limits its joints declare."""

    urdf: Path
    effort_limits: dict[str, float]  # [N m] or [N] of each joint with a <limit effort>


def example_robot_data() -> Path:
    """The installed example-robot-data share folder (its ``robots/`` holds the models)."""
    rel = Path("cmeel.prefix/share/example-robot-data")
    for entry in map(Path, sys.path):
        if (entry / rel / "robots").is_dir():
            return entry / rel
    raise ModelError("cannot find example-robot-data: install the package 'example-robot-data'")


def resolve(uri: str, base: Path) -> Path:
    """The file a model URI names: package://example-robot-data/..., file://..., or a path
    relative to `base`; a ModelError for any other package."""
    if uri.startswith(_ERD):
        return example_robot_data() / uri[len(_ERD) :]
    if uri.startswith("package://"):
        raise ModelError(f"cannot resolve {uri!r}: only package://example-robot-data/ is known")
    return (base / uri.removeprefix("file://")).resolve()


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


def converted_model(model: str) -> ConvertedModel:
    """The cached Drake-ready URDF of `model` (a package://example-robot-data URL or an
    absolute path), converting it first if needed (or the cache is broken).

    Raises ModelError, one sentence, when the model is missing or the cache directory is
    refused (`cache_root`) or cannot be written.
    """
    src = resolve(model, Path("/"))
    if not src.is_file():
        raise ModelError(f"the robot model {model!r} is not a file ({src})")
    return _converted(str(src), src.stat().st_mtime_ns)


@cache
def _converted(src_name: str, _mtime_ns: int) -> ConvertedModel:
    src = Path(src_name)
    root = cache_root()
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    key = hashlib.sha256(f"{_CACHE_FORMAT}:{src}:{digest}".encode()).hexdigest()[:12]
    target = root / f"{src.stem}-{key}"
    manifest = _read_manifest(target, src.stem)
    if manifest is None:
        try:
            _build_cache(src, target)
        except OSError as e:
            why = e.strerror or type(e).__name__
            raise ModelError(
                f"cannot write the robot model cache in {str(root)!r}: {why}; "
                "set CCB_CACHE_DIR to a writable absolute path"
            ) from None
        manifest = _read_manifest(target, src.stem)
        if manifest is None:
            raise ModelError(f"the robot model cache at {str(target)!r} could not be built")
    return ConvertedModel(target / f"{src.stem}.urdf", manifest["effort_limits"])


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _read_manifest(target: Path, stem: str) -> dict | None:
    """The cache's manifest, or None when it is missing, unreadable, malformed, of another
    format, or any file's SHA-256 differs from the one it lists (a mesh corrupted in place,
    a truncated write)."""
    try:
        manifest = json.loads((target / "manifest.json").read_text(encoding="utf-8"))
        if not isinstance(manifest, dict) or manifest.get("format") != _CACHE_FORMAT:
            return None
        limits, files = manifest["effort_limits"], manifest["files"]
        if not (
            isinstance(limits, dict)
            and all(is_finite(v) and v > 0 for v in limits.values())
            and isinstance(files, dict)
            and f"{stem}.urdf" in files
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
        text = src.read_text(encoding="utf-8")
        try:
            root = ET.fromstring(text)
        except ET.ParseError as e:
            raise ModelError(f"the robot model {str(src)!r} is not valid XML: {e}") from None
        collision = {m.get("filename") for m in root.iterfind(".//collision/geometry/mesh")}
        outputs: dict[str, str] = {}
        for uri in sorted({m.get("filename") for m in root.iterfind(".//mesh")}):
            mesh = resolve(uri, src.parent)
            if not mesh.is_file():
                raise ModelError(f"the robot model's mesh {uri!r} is not a file ({mesh})")
            rel = _cache_name(uri)
            _convert(mesh, tmp / rel, decimate=uri not in collision)
            outputs[uri] = rel
        # Drake ignores <safety_controller> with a warning at every parse: drop it here.
        text = re.sub(r"\s*<safety_controller\b[^>]*/>", "", text)
        # Relative to the URDF: Drake resolves them against its directory, wherever it is.
        out = re.sub(
            r'filename="([^"]+)"',
            lambda m: f'filename="{outputs.get(m.group(1), m.group(1))}"',
            text,
        )
        (tmp / f"{src.stem}.urdf").write_text(out, encoding="utf-8")
        files = {
            path.relative_to(tmp).as_posix(): _sha256(path)
            for path in sorted(tmp.rglob("*"))
            if path.is_file()
        }
        manifest = {
            "format": _CACHE_FORMAT,
            "source": str(src),
            "effort_limits": _effort_limits(root),
            "files": files,
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1), encoding="utf-8")
        _install(tmp, target, src.stem)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _cache_name(uri: str) -> str:
    """Where a mesh's OBJ goes in the cache: its path under its package (or below the
    URDF), with the extension .obj."""
    rel = uri[len(_ERD) :] if uri.startswith(_ERD) else "local/" + uri.removeprefix("file://")
    parts = [p for p in Path(rel).parts if p not in ("", ".", "..", "/")]
    return Path(*parts).with_suffix(".obj").as_posix()


def _install(tmp: Path, target: Path, stem: str) -> None:
    """Rename the built `tmp` to `target`; a whole cache already there (another process won
    the race) is kept, a broken one (or a file) is moved aside and removed."""
    for attempt in range(3):
        try:
            os.rename(tmp, target)
            return
        except OSError:
            if _read_manifest(target, stem) is not None:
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


def _effort_limits(root) -> dict[str, float]:
    limits = {}
    for joint in root.iterfind("joint"):
        limit = joint.find("limit")
        if limit is not None and limit.get("effort") is not None:
            value = float(limit.get("effort"))
            if value > 0:
                limits[joint.get("name")] = value
    return limits


def _convert(mesh: Path, obj: Path, decimate: bool) -> None:
    """Write one mesh as OBJ: a collision mesh as its convex hull, a visual decimated."""
    import fast_simplification
    import trimesh

    loaded = trimesh.load(mesh, force="mesh")
    if not decimate:
        loaded = loaded.convex_hull  # Drake collides with a mesh's convex hull anyway
    elif len(loaded.faces) > _VISUAL_MAX_FACES:
        reduction = 1.0 - _VISUAL_MAX_FACES / len(loaded.faces)
        points, faces = fast_simplification.simplify(loaded.vertices, loaded.faces, reduction)
        loaded = trimesh.Trimesh(points, faces, process=False)
    obj.parent.mkdir(parents=True, exist_ok=True)
    loaded.export(obj, file_type="obj", include_normals=False, include_texture=False)
