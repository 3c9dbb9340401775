"""Files written atomically, so that a half-written file never replaces a good one, and
YAML read safely (`load_yaml`), so that no input file can expand without bound."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import stat
import sys
import tempfile
from pathlib import Path

import yaml


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write `text` to `path` so that a reader sees the old file or the new, never half.

    A regular file (or none) is replaced by a temporary file beside it, fsynced and renamed
    over it. A symlink is followed: its target is replaced and the link kept. A device, a
    pipe or a file descriptor's name (``/dev/stdout``, even redirected to a file) is written
    through (appended), never replaced. A directory is refused (IsADirectoryError).
    """
    path = Path(path)
    kind = _kind(path)
    if kind == "directory":
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    if kind == "special":  # appended: /dev/stdout redirected to a file keeps what came before
        with open(path, "a", encoding="utf-8", errors="backslashreplace") as f:
            f.write(text)
        return path
    target = Path(os.path.realpath(path))  # a symlink's target, even a dangling one
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # an ancestor is a file: say so, not mkdir's "File exists"
        not_a_dir = NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path.parent))
        raise not_a_dir from None
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", errors="backslashreplace") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


_DESCRIPTORS = ("/dev/stdout", "/dev/stderr", "/dev/fd/", "/proc/self/fd/")


def _kind(path: Path) -> str:
    """'missing', 'file', 'directory' or 'special', through links. Special: a device, pipe
    or socket, and a file descriptor's name (``/dev/stdout``), which is written through
    even when it is a regular file (a redirect) lest the rename swap the shell's file."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # writing will say which
        return "missing"
    if stat.S_ISDIR(mode):
        return "directory"
    if not stat.S_ISREG(mode) or os.path.abspath(path).startswith(_DESCRIPTORS):
        return "special"
    return "file"


def check_outputs(
    outputs: dict[str, str | Path | None],
    error: type[Exception],
    inputs: dict[str, str | Path | None] | None = None,
) -> None:
    """Refuse, before any work starts, outputs that would fail or lose data at its end.

    `outputs` and `inputs` map a name for messages (``--json``, ``the checkpoint``) to a
    path, or None when not given. Each output must be UTF-8 text, non-empty, not a directory
    nor a mount point, and writable: a regular file is probed by opening it to append
    (nothing is written) and by a temporary file beside it (for the atomic rename); a
    missing one by a temporary file in its nearest existing directory (none is created). No
    two outputs, and no output and input, may be one file (by path through links and
    ``..``, and by inode); two names of one special file (``/dev/stdout``) are allowed.
    """
    seen: dict[object, str] = {}
    for name, path in (inputs or {}).items():
        if path is not None:
            for key in _identities(Path(path)):
                seen.setdefault(key, name)
    kept: dict[object, str] = {}
    for name, path in outputs.items():
        if path is None:
            continue
        text = str(path)
        if not text.strip():
            raise error(f"{name} is an empty path.")
        try:
            text.encode("utf-8")
        except UnicodeEncodeError:
            raise error(f"{name} is not UTF-8 text: {text.encode('utf-8', 'replace')!r}.") from None
        path = Path(path)
        try:
            kind = _kind(path)
            if kind == "directory":
                raise error(f"{name} {path} is a directory, not a file.")
            if kind != "special":
                for key in _identities(path):
                    if key in seen or key in kept:
                        other = seen.get(key) or kept[key]
                        raise error(f"{other} and {name} are one file ({path}): name two files.")
                    kept[key] = name
            _probe(path, kind)
        except OSError as e:
            raise error(f"cannot write {name} {path}: {e.strerror or e}.") from None


def _identities(path: Path) -> list:
    """What makes two names one file: the resolved path, and (dev, inode) if it exists."""
    keys: list = []
    with contextlib.suppress(OSError, ValueError):
        keys.append(os.path.realpath(path))
        st = os.stat(path)
        keys.append((st.st_dev, st.st_ino))
    return keys


def _probe(path: Path, kind: str) -> None:
    if kind == "special":
        if not os.access(path, os.W_OK):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return
    target = Path(os.path.realpath(path))
    if kind == "file":
        if os.stat(target).st_dev != os.stat(target.parent).st_dev:  # a bind mount: no rename
            raise OSError(errno.EBUSY, "a mount point cannot be replaced", str(path))
        with open(target, "a"):
            pass
    directory = target.parent
    while not directory.exists():  # the nearest existing ancestor, which writing will fill
        directory = directory.parent
    if not directory.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(directory))
    fd, tmp = tempfile.mkstemp(prefix=".ccb-probe.", suffix=".tmp", dir=directory)
    os.close(fd)
    os.unlink(tmp)


def read_bounded(path: str | Path, limit: int) -> bytes:
    """The bytes of the regular file at `path`; OSError for anything else (a FIFO, which
    would wait for a writer; /dev/zero) and past `limit` bytes (read one byte beyond)."""
    mode = os.stat(path).st_mode
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    if not stat.S_ISREG(mode):  # opening a FIFO would wait for a writer
        raise OSError(errno.EINVAL, "not a regular file", str(path))
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise OSError(errno.EFBIG, f"larger than {limit >> 20} MiB", str(path))
    return data


def atomic_write_json(path: str | Path, data) -> Path:
    """Write `data` as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2, ensure_ascii=False) + "\n")


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")  # NaN and Infinity: ccb never writes them


def read_records(path: str | Path, error: type[Exception], what: str, header=None):
    """(header, records) of a JSONL file: one JSON object a line, the first one a header when
    `header` = (key, value) names it. ((None or no header), []) when the file is missing.

    A last line without its newline is what a killed writer leaves, and is dropped; a bad
    line elsewhere, or a missing header, raises `error` naming `what` and the line.
    """
    path = Path(path)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # opening a FIFO would wait for a writer
            raise error(f"the {what} {path} is not a regular file")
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
            record = json.loads(line, parse_constant=_no_constant)
        except (json.JSONDecodeError, RecursionError, ValueError):  # too deep, NaN
            record = None
        if not isinstance(record, dict):
            raise error(f"the {what} {path}: line {number} is corrupt")
        records.append(record)
    if header is None or not records:
        return None, records
    key, value = header
    if isinstance(records[0].get(key), str) and records[0][key] != value:
        raise error(
            f"{path} is a {what} of another format ({records[0][key]!r}, this ccb writes "
            f"{value!r}); run without --resume to start over"
        )
    if records[0].get(key) != value:
        raise error(f"{path} is not a ccb {what} (no header line)")
    return records[0], records[1:]


# ---- YAML -------------------------------------------------------------------------------

MAX_YAML_BYTES = 1 << 20  # [bytes] a scenario, basis, furniture or goal scene is a few KB
MAX_DIGITS = 100  # an integer longer than this is no seed, count or size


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

    def construct_yaml_int(self, node):
        if len(node.value) > MAX_DIGITS:  # Python refuses such decimals, and prints no hex
            raise yaml.constructor.ConstructorError(
                None, None, f"a number of over {MAX_DIGITS} digits", node.start_mark
            )
        return super().construct_yaml_int(node)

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


_SafeLoader.add_constructor("tag:yaml.org,2002:int", _SafeLoader.construct_yaml_int)


def load_yaml(source: str | Path, error: type[Exception], what: str):
    """The data of YAML text, or of the file at `source` when it is a `Path`.

    Refused, as `error` with one sentence naming `what`: a file that cannot be read or is
    over `MAX_YAML_BYTES`, invalid YAML (with its line and column), aliases, duplicate keys,
    and nesting too deep for the parser.
    """
    if isinstance(source, Path):
        try:
            text = read_bounded(source, MAX_YAML_BYTES).decode("utf-8")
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
    except ValueError as e:  # a float's overflow, or another value PyYAML cannot make
        raise error(f"{what} holds a value that cannot be read: {e}.") from None


# ---- run logs ---------------------------------------------------------------------------


def lock_path(path: str | Path) -> Path:
    """The lock file of the run log at `path`: ``<path>.lock`` beside the file the name
    resolves to, so that two names of one log (a symlink) share one lock."""
    path = Path(os.path.realpath(path))
    return path.with_name(path.name + ".lock")


def run_id(header: dict) -> str:
    """A short hash of a run's header: every record of the run carries it."""
    text = json.dumps(header, sort_keys=True, ensure_ascii=False, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class RunLog:
    """The JSON-lines log of one long run (walkouts, assembly trials), for `resume`.

    The file holds a header naming the run (its `kind` key holds the format), then one record
    a line, each stamped ``"run": run_id(header)`` and flushed and fsynced as it is appended.

    One writer at a time: `open` takes an exclusive lock on ``<path>.lock`` (flock), held
    until `close`, so a second run on the same file fails at once naming the process that
    holds it; the kernel drops the lock with its holder, even a killed one. Resuming checks
    the header and then every record: one that does not carry this run's id, or that
    `check` refuses, is an `error`, never data.
    """

    def __init__(self, path: str | Path, header: dict, *, kind: str, error: type, what: str):
        self.path, self.header, self.kind = Path(path), header, kind
        self.error, self.what, self.id = error, what, run_id(header)
        self._lock: int | None = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self, resume: bool = False, check=None) -> list[dict]:
        """Lock the log and start it: with `resume`, the records it holds for this run (each
        passed to ``check(record, line)`` first), rewritten with the header; else the header
        alone, replacing any file."""
        check_outputs({f"the {self.what}": self.path}, self.error)
        self._acquire()
        try:
            kept = self._resumed(check) if resume else []
            stamped = [{**r, "run": self.id} for r in kept]
            lines = "".join(
                json.dumps(x, ensure_ascii=False) + "\n" for x in [self.header, *stamped]
            )
            atomic_write_text(self.path, lines)
        except OSError as e:
            self.close()
            raise self.error(f"cannot write the {self.what} {self.path}: {e.strerror or e}.") from e
        except BaseException:
            self.close()
            raise
        return kept

    def append(self, record: dict) -> None:
        """Append one record as one JSON line, flushed and fsynced. An unterminated tail (from
        a killed writer) is cut off first, so it can never glue onto this line."""
        line = json.dumps({**record, "run": self.id}, ensure_ascii=False, allow_nan=False)
        try:
            with open(self.path, "a+b") as f:
                size = f.seek(0, os.SEEK_END)
                if size:
                    f.seek(size - 1)
                    if f.read(1) != b"\n":
                        f.seek(0)
                        f.truncate(f.read().rfind(b"\n") + 1)
                f.write(line.encode("utf-8", "backslashreplace") + b"\n")
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            raise self.error(f"cannot write the {self.what} {self.path}: {e.strerror or e}.") from e

    def close(self) -> None:
        """Release the lock (removing its file); the log stays."""
        if self._lock is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(lock_path(self.path))
        os.close(self._lock)
        self._lock = None

    def _acquire(self) -> None:
        lock = lock_path(self.path)
        for _ in range(10):  # the holder may remove the file between our open and flock
            try:
                lock.parent.mkdir(parents=True, exist_ok=True)
                # never through a link, and never a file with other names: it is truncated
                fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            except OSError as e:
                why = "it is a symbolic link" if e.errno == errno.ELOOP else e.strerror or e
                raise self.error(f"cannot lock the {self.what} with {lock}: {why}.") from None
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
                os.close(fd)
                raise self.error(
                    f"cannot lock the {self.what} with {lock}: it is not a plain file of its "
                    f"own; remove it."
                )
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.read(fd, 512).decode("utf-8", "replace").strip() or "another process"
                os.close(fd)
                raise self.error(
                    f"the {self.what} {self.path} is in use by {holder}; wait for it to end or "
                    f"write elsewhere."
                ) from None
            try:
                same = st.st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                command = " ".join(sys.argv[:4]) if sys.argv else "python"
                os.ftruncate(fd, 0)
                os.write(fd, f"process {os.getpid()} ({command})\n".encode(errors="replace"))
                self._lock = fd
                return
            os.close(fd)  # we locked a file its holder had just removed: take the new one
        raise self.error(f"cannot lock the {self.what} with {lock}: it keeps changing.")

    def _resumed(self, check) -> list[dict]:
        found, records = read_records(
            self.path, self.error, self.what, (self.kind, self.header[self.kind])
        )
        if found is None:
            return []
        difference = _first_difference(found, self.header)
        if difference is not None:
            key, theirs, ours = difference
            raise self.error(
                f"the {self.what} {self.path} belongs to another run ({key} is {theirs!r} "
                f"there, {ours!r} here); run without --resume to start over."
            )
        kept = []
        for line, record in enumerate(records, 2):
            if record.pop("run", None) != self.id:
                raise self.error(
                    f"the {self.what} {self.path}: line {line} belongs to another run (two "
                    f"processes wrote it?); run without --resume to start over."
                )
            if check is not None:
                check(record, line)
            kept.append(record)
        return kept


def _first_difference(a, b, key: str = ""):
    """(dotted key, a's value, b's value) where two JSON values first differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in dict.fromkeys([*a, *b]):
            d = _first_difference(a.get(k), b.get(k), f"{key}.{k}" if key else k)
            if d is not None:
                return d
        return None
    return None if a == b else (key, a, b)
