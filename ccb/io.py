"""Files written atomically, so that a half-written file never replaces a good one, and
YAML read safely (`load_yaml`), so that no input file can expand without bound."""

from __future__ import annotations

import errno
import json
import os
import tempfile
from pathlib import Path

import yaml


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write `text` to a temporary file beside `path`, fsync it, then rename it over `path`."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # an ancestor is a file: say so, not mkdir's "File exists"
        not_a_dir = NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path.parent))
        raise not_a_dir from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_json(path: str | Path, data) -> Path:
    """Write `data` as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2, ensure_ascii=False) + "\n")


def read_records(path: str | Path, error: type[Exception], what: str, header=None):
    """(header, records) of a JSONL file: one JSON object a line, the first one a header when
    `header` = (key, value) names it. ((None or no header), []) when the file is missing.

    A last line without its newline is what a killed writer leaves, and is dropped; a bad
    line elsewhere, or a missing header, raises `error` naming `what` and the line.
    """
    path = Path(path)
    try:
        lines = path.read_text("utf-8", errors="replace").split("\n")[:-1]
    except FileNotFoundError:
        return None, []
    except OSError as e:
        raise error(f"cannot read the {what} {path}: {e.strerror or e}") from e
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if not isinstance(record, dict):
            raise error(f"the {what} {path}: line {number} is corrupt")
        records.append(record)
    if header is None or not records:
        return None, records
    key, value = header
    if records[0].get(key) != value:
        raise error(f"{path} is not a ccb {what} (no header line)")
    return records[0], records[1:]


# ---- YAML -------------------------------------------------------------------------------

MAX_YAML_BYTES = 1 << 20  # [bytes] a scenario, basis, furniture or goal scene is a few KB


class _SafeLoader(yaml.SafeLoader):
    """A SafeLoader that refuses aliases (``*name``, so also ``<<: *name``: a 500-byte
    "billion laughs" file expands to gigabytes) and duplicate mapping keys (PyYAML keeps the
    last one silently)."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not allowed", self.peek_event().start_mark
            )
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                repeated = key in seen
            except TypeError:  # a list or mapping as a key
                raise yaml.constructor.ConstructorError(
                    None, None, "a key is not text", key_node.start_mark
                ) from None
            if repeated:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key '{key}'", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_yaml(source: str | Path, error: type[Exception], what: str):
    """The data of YAML text, or of the file at `source` when it is a `Path`.

    Refused, as `error` with one sentence naming `what`: a file that cannot be read or is
    over `MAX_YAML_BYTES`, invalid YAML (with its line and column), aliases, duplicate keys,
    and nesting too deep for the parser.
    """
    if isinstance(source, Path):
        try:
            if source.stat().st_size > MAX_YAML_BYTES:
                raise error(f"{what} is larger than {MAX_YAML_BYTES >> 20} MiB.")
            text = source.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else type(e).__name__
            raise error(f"cannot read {what}: {why}.") from None
    else:
        text = source
        if len(text) > MAX_YAML_BYTES:
            raise error(f"{what} is larger than {MAX_YAML_BYTES >> 20} MiB.")
    try:
        return yaml.load(text, Loader=_SafeLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise error(f"{what} is not valid YAML{where}: {e.problem}.") from None
    except yaml.YAMLError as e:
        raise error(f"{what} is not valid YAML: {e}.") from None
    except RecursionError:
        raise error(f"{what} is nested too deeply.") from None
