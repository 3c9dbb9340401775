"""Signals to `ccb estimate` with a process pool: SIGINT, SIGTERM, SIGHUP and SIGKILL of the
main process leave no process behind (the fork server and its workers hold ~650 MB), and an
interrupted run keeps its checkpoint and resumes. Real processes, Linux /proc, bounded waits."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc")

# Walkouts per composition (2 compositions, chunks of 10, 2 workers): enough that the run
# outlasts the signal on a fast host (100 walkouts, 0.6 s in all, ended first).
N = 300
MARK = "CCB_SIGNAL_TEST"  # an environment variable every descendant inherits
STARTED_TIMEOUT = 90.0  # [s] until the checkpoint holds a few walkouts (pool start ~5-15 s)
EXIT_TIMEOUT = 15.0  # [s] for ccb to exit after the signal
GONE_TIMEOUT = 5.0  # [s] after ccb's exit for every descendant to be gone
RESUME_TIMEOUT = 120.0  # [s]
STATUS = {"SIGINT": 130, "SIGTERM": 143, "SIGHUP": 129, "SIGKILL": -signal.SIGKILL}
MESSAGE = {
    "SIGINT": "ccb: interrupted",
    "SIGTERM": "ccb: stopped by SIGTERM",
    "SIGHUP": "ccb: stopped by SIGHUP",
}


def marked(mark: str) -> dict[int, str]:
    """Live processes whose environment holds ``MARK=mark``, however reparented: pid →
    command line. A zombie has no environment left, and no memory."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:  # exited meanwhile, or not ours
            continue
        if f"{MARK}={mark}".encode() in environ:
            found[int(entry.name)] = command
    return found


def descendants(pid: int) -> set[int]:
    """The processes below ``pid`` by their parent links in /proc/PID/stat."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    below, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - below
        below |= frontier
    return below


def lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def wait_gone(mark: str) -> dict[int, str]:
    """The marked processes still alive after up to GONE_TIMEOUT."""
    deadline = time.monotonic() + GONE_TIMEOUT
    while (left := marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def kill_marked(mark: str) -> None:
    """SIGKILL whatever a failure left, so that it does not hold ~650 MB."""
    for pid in marked(mark):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def estimate_args(out: Path) -> list[str]:
    return [
        sys.executable, "-m", "ccb.cli", "estimate", "insert", "--walkouts", str(N),
        "--workers", "2", "--seed", "0", "--quiet", "--out", str(out),
    ]  # fmt: skip


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM", "SIGHUP", "SIGKILL"])
def test_a_signal_leaves_no_process_behind(tmp_path, name):
    mark = uuid.uuid4().hex
    out, ckpt = tmp_path / "X.json", tmp_path / "X.json.ckpt.jsonl"
    stderr_path = tmp_path / "stderr"
    # Files, not pipes: a descendant left behind would hold a pipe open and hang the reader.
    with open(tmp_path / "stdout", "w") as stdout, open(stderr_path, "w") as stderr:
        process = subprocess.Popen(
            estimate_args(out), cwd=tmp_path, stdout=stdout, stderr=stderr,
            env={**os.environ, MARK: mark}, start_new_session=True,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + STARTED_TIMEOUT
        while lines(ckpt) < 1 + 3:  # the header and a few walkouts
            assert process.poll() is None, stderr_path.read_text()
            assert time.monotonic() < deadline, f"no walkouts in {STARTED_TIMEOUT:g} s"
            time.sleep(0.01)
        before = marked(mark)
        assert process.pid in before
        assert descendants(process.pid) <= set(before)  # the marker finds the whole tree
        forked = [c for c in before.values() if "multiprocessing.forkserver" in c]
        assert len(forked) >= 3, before  # the fork server and both workers
        kept = ckpt.read_bytes()
        kept = kept[: kept.rindex(b"\n") + 1]  # the walkouts written before the signal
        assert process.poll() is None, "the run ended before the signal"

        os.kill(process.pid, getattr(signal, name))  # the main process only
        assert process.wait(timeout=EXIT_TIMEOUT) == STATUS[name], stderr_path.read_text()
        assert not (left := wait_gone(mark)), f"left behind after {name}: {left}"

        if name == "SIGKILL":
            return
        assert stderr_path.read_text().splitlines() == [MESSAGE[name]]
        assert ckpt.read_bytes().startswith(kept)  # nothing written is lost
        if name == "SIGHUP":
            return
        done = subprocess.run(
            [*estimate_args(out), "--resume"], cwd=tmp_path, capture_output=True, text=True,
            timeout=RESUME_TIMEOUT,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        table = json.loads(out.read_text())
        assert [e["n"] for e in table["estimates"]] == [N, N]
        text = ckpt.read_bytes()
        assert text.startswith(kept)  # the walkouts from before the signal, not rerun
        records = [json.loads(line) for line in text.splitlines()[1:]]
        assert sorted((r["composition_label"], r["index"]) for r in records) == sorted(
            (label, i) for label in ("pos ◁ rot", "rot ◁ pos") for i in range(N)
        )  # every walkout exactly once
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=EXIT_TIMEOUT)
        kill_marked(mark)


KEPT_POOL = """
import time
from pathlib import Path

from ccb.diagrams.runner import run_walkouts
from ccb.diagrams.walkout import WalkoutConfig

if __name__ == "__main__":
    config = WalkoutConfig(fidelity="kinematic", steps=20)
    run_walkouts(config, ["pos ◁ rot", "rot ◁ pos"], 2, 0, workers=2, progress=False)
    Path("done").touch()  # the pool stays, idle, for the next run
    time.sleep(600)
"""


def test_a_killed_python_process_takes_its_idle_kept_pool_along(tmp_path):
    mark = uuid.uuid4().hex
    (tmp_path / "kept.py").write_text(KEPT_POOL)
    process = subprocess.Popen(
        [sys.executable, "kept.py"], cwd=tmp_path, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, env={**os.environ, MARK: mark}, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + STARTED_TIMEOUT
        while not (tmp_path / "done").exists():
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        forked = [c for c in marked(mark).values() if "multiprocessing.forkserver" in c]
        assert len(forked) == 3, forked  # the fork server and both idle workers
        process.kill()
        assert process.wait(timeout=EXIT_TIMEOUT) == -signal.SIGKILL
        assert not (left := wait_gone(mark)), f"left behind: {left}"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=EXIT_TIMEOUT)
        kill_marked(mark)
