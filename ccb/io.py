"""Files written atomically, so that a half-written file never replaces a good one."""

from __future__ import annotations

import errno
import json
import os
import tempfile
from pathlib import Path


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
