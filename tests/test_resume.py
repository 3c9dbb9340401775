"""Nothing lost: `ccb estimate` and `ccb assemble` killed with SIGKILL resume to the results
of an uninterrupted run, and an output file is replaced only by a complete one."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import ccb
from ccb.basis import default_basis
from ccb.cli import main
from ccb.errors import EstimatesError
from ccb.estimates import load_estimates
from ccb.io import atomic_write_json, atomic_write_text

TIMING = {"seconds", "wall_s", "execution_s", "planning_s", "selection_s"}
# Walkouts per composition: 2 compositions, chunks of 10, so 8 checkpoint writes, dynamic so
# that they come about 50 ms apart on a fast host (kinematic, 12 ms: a kill could miss them).
N = 40


def untimed(data):
    if isinstance(data, dict):
        return {k: untimed(v) for k, v in data.items() if k not in TIMING}
    if isinstance(data, list):
        return [untimed(v) for v in data]
    return data


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    """`ccb ARGS` in its own process group, so that a kill reaches its workers too."""
    return subprocess.Popen(
        [sys.executable, "-m", "ccb.cli", *args], cwd=cwd, start_new_session=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def lines(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def kill_when(process: subprocess.Popen, path: Path, at_least: int, timeout=240) -> int:
    """SIGKILL the process group once `path` has `at_least` lines; the line count then."""
    deadline = time.monotonic() + timeout
    while lines(path) < at_least:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, f"{path} never reached {at_least} lines"
        time.sleep(0.005)
    os.killpg(process.pid, signal.SIGKILL)
    process.communicate()
    assert process.returncode == -signal.SIGKILL
    return lines(path)


def finish(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", *args], cwd=cwd, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done


# ---- ccb estimate -----------------------------------------------------------------------


def estimate_args(out: Path) -> list[str]:
    return [
        "estimate", "insert", "--walkouts", str(N), "--fidelity", "dynamic", "--workers", "2",
        "--seed", "0", "--quiet", "--out", str(out),
    ]  # fmt: skip


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> dict:
    where = tmp_path_factory.mktemp("uninterrupted")
    finish(estimate_args(where / "est.json"), where)
    return json.loads((where / "est.json").read_text())


@pytest.mark.parametrize(
    ("at_least", "point"), [(1, "after the header"), (41, "mid-run"), (61, "near the end")]
)
def test_a_killed_estimate_resumes_to_the_same_table(tmp_path, uninterrupted, at_least, point):
    out = tmp_path / "est.json"
    ckpt = tmp_path / "est.json.ckpt.jsonl"
    kept = kill_when(start(estimate_args(out), tmp_path), ckpt, at_least)
    assert at_least <= kept < 2 * N + 1, point  # killed before the last walkout was written
    assert not out.exists()  # the table is written only at the end
    finish([*estimate_args(out), "--resume"], tmp_path)
    resumed = json.loads(out.read_text())
    assert untimed(resumed) == untimed(uninterrupted)
    assert resumed["estimates"][0]["n"] == N
    records = [json.loads(line) for line in ckpt.read_text().splitlines()[1:]]
    assert sorted((r["composition_label"], r["index"]) for r in records) == sorted(
        (label, i) for label in ("pos ◁ rot", "rot ◁ pos") for i in range(N)
    )  # every walkout exactly once: none lost, none run twice into the checkpoint


# ---- ccb assemble -----------------------------------------------------------------------


def estimates_args() -> list[str]:
    """The default estimates when they load, else the shipped Table I file."""
    try:
        load_estimates(default_basis(), ["insert"])
        return []
    except EstimatesError:
        return ["--estimates", str(Path(ccb.__file__).parent / "data" / "estimates_insert.json")]


def test_a_killed_assembly_resumes_to_the_same_trials(tmp_path):
    args = ["assemble", "swivel_chair", "--trials", "2", "--seed", "0", "--quiet"]
    args += estimates_args()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    reference = start([*args, "--json", "out.json"], tmp_path / "a")  # runs beside the kill

    results = tmp_path / "b" / "out.json.trials.jsonl"
    kept = kill_when(start([*args, "--json", "out.json"], tmp_path / "b"), results, 2)
    assert kept == 2  # the header and trial 0; trial 1 was running
    assert not (tmp_path / "b" / "out.json").exists()
    finish([*args, "--json", "out.json", "--resume"], tmp_path / "b")
    resumed = json.loads((tmp_path / "b" / "out.json").read_text())

    _, err = reference.communicate(timeout=600)
    assert reference.returncode == 0, err
    full = json.loads((tmp_path / "a" / "out.json").read_text())
    assert [t["seed"] for t in resumed["trials"]] == [0, 1]
    for a, b in zip(resumed["trials"], full["trials"], strict=True):
        for key in ("success", "failure", "connects", "events", "sim_s", "plan"):
            assert untimed(a[key]) == untimed(b[key]), (a["seed"], key)
    assert untimed(resumed["summary"]) == untimed(full["summary"])
    assert lines(results) == 3  # the header and each trial once


# ---- atomic output files ------------------------------------------------------------------


def only_file(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


@pytest.mark.parametrize("where", ["os.replace", "os.fsync"])
def test_a_write_that_fails_midway_leaves_the_good_file(tmp_path, monkeypatch, where):
    path = tmp_path / "out.json"
    atomic_write_json(path, {"good": True})
    good = path.read_text()

    def fail(*args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(where, fail)
    with pytest.raises(OSError, match="No space left"):
        atomic_write_json(path, {"good": False, "big": "x" * 100_000})
    assert path.read_text() == good
    assert only_file(tmp_path) == ["out.json"]  # the temporary file is gone


def test_a_serializer_that_fails_leaves_the_good_file(tmp_path):
    path = tmp_path / "out.json"
    atomic_write_json(path, {"good": True})
    with pytest.raises(TypeError):
        atomic_write_json(path, {"good": object()})
    assert json.loads(path.read_text()) == {"good": True}
    assert only_file(tmp_path) == ["out.json"]


def test_the_cli_json_survives_a_failed_write(tmp_path, monkeypatch, capsys):
    path = tmp_path / "plan.json"
    assert main(["plan", "table", "--json", str(path)]) == 0
    good = path.read_text()
    capsys.readouterr()

    def fail(*args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("os.replace", fail)
    assert main(["plan", "swivel_chair", "--json", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"ccb: error: cannot write {path}: No space left on device\n"
    assert path.read_text() == good
    assert only_file(tmp_path) == ["plan.json"]


WRITER = """
import sys
from ccb.io import atomic_write_text
path, n = sys.argv[1], 0
print("ready", flush=True)
while True:
    n += 1
    atomic_write_text(path, str(n % 10) * 2_000_000 + "\\n")
"""


@pytest.mark.parametrize("delay", [0.05, 0.2, 0.45])
def test_a_writer_killed_at_any_moment_leaves_a_whole_file(tmp_path, delay):
    path = tmp_path / "big.txt"
    atomic_write_text(path, "0" * 2_000_000 + "\n")
    writer = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True
    )
    assert writer.stdout.readline() == "ready\n"
    time.sleep(delay)
    writer.send_signal(signal.SIGKILL)
    writer.communicate()
    text = path.read_text()
    assert len(text) == 2_000_001 and text.endswith("\n")
    assert len(set(text[:-1])) == 1  # one whole version, never a mix or a truncation
