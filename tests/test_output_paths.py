"""Outputs are checked before any work starts, and never replace what is not a regular file.

Colliding outputs used to lose data silently (--out X --json X: the summary replaced the
table), an unwritable --json failed only at the end of the run (40 s of `ccb bench`, or
every walkout of an estimate), and the atomic rename replaced /dev/stdout and /dev/full with
plain files.
"""

import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from clitools import ccb, refused

import ccb as ccb_module
from ccb.errors import CcbError
from ccb.io import atomic_write_text, check_outputs

KINEMATIC = ("--fidelity", "kinematic", "--steps", "20", "--workers", "1", "--quiet")


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["estimate", "insert", "--out", "X", "--json", "X"], ["--out and --json are one file"]),
        (["estimate", "insert", "--out", "X", "--json", "X.ckpt.jsonl"], ["checkpoint and --json"]),
        (["estimate", "insert", "--out", "d/../X", "--json", "X"], ["are one file"]),
        (
            ["assemble", "table", "--json", "T", "--record", "T.trials.jsonl"],
            ["trials file and --record"],
        ),
        (["station", "--record", "S", "--json", "S"], ["--json and --record are one file"]),
        (["compose", "--composition", "pos ◁ rot", "--record", "C", "--json", "./C"], ["one file"]),
        (["estimate", "insert", "--out", ""], ["--out: expected a path, got an empty string"]),
        (["plan", "table", "--json", " "], ["--json: expected a path"]),
        (
            ["bench", "--json", "file/x.json"],
            ["cannot write --json file/x.json", "Not a directory"],
        ),
        (["bench", "--json", "."], ["is a directory"]),
        (["assemble", "table", "--json", "."], ["--json . is a directory"]),
        (["estimate", "insert", "--json", "file/s.json"], ["cannot write --json file/s.json"]),
        (["estimate", "insert", "--out", "file/t.json"], ["cannot write --out"]),
    ],
)
def test_outputs_that_would_collide_or_fail_are_refused_before_any_work(tmp_path, args, words):
    (tmp_path / "file").write_text("a file, not a directory")
    (tmp_path / "d").mkdir()
    started = time.monotonic()
    refused(ccb(*args, cwd=tmp_path), *words)
    assert time.monotonic() - started < 30  # [s] no walkout, trial or bench ran first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "file"]  # nothing written


def test_a_link_to_the_same_file_is_the_same_output(tmp_path):
    (tmp_path / "link.json").symlink_to(tmp_path / "t.json")
    refused(ccb("estimate", "insert", "--out", "t.json", "--json", "link.json", cwd=tmp_path),
            "one file")  # fmt: skip


def test_special_files_are_written_through_and_links_followed(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    atomic_write_text(fifo, "through\n")
    reader.join(timeout=10)
    assert got == ["through\n"] and stat.S_ISFIFO(os.lstat(fifo).st_mode)  # still a pipe
    target, link = tmp_path / "sub" / "t.json", tmp_path / "link.json"
    link.symlink_to(target)
    atomic_write_text(link, "new\n")  # a dangling link: its target is made
    assert link.is_symlink() and target.read_text() == "new\n"
    with pytest.raises(IsADirectoryError):
        atomic_write_text(tmp_path, "x")


def test_the_cli_writes_json_through_to_stdout(tmp_path):
    done = ccb("plan", "table", "--json", "/dev/stdout", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert '"furniture": "table"' in done.stdout
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_a_full_device_is_a_clear_error_and_stays_a_device(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    refused(ccb("plan", "table", "--json", "/dev/full", cwd=tmp_path), "No space left on device")
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_check_outputs_refuses_collisions_and_allows_two_special_files(tmp_path):
    check_outputs({"a": "/dev/null", "b": "/dev/null", "c": None}, CcbError)
    with pytest.raises(CcbError, match="a and b are one file"):
        check_outputs({"a": tmp_path / "x", "b": tmp_path / "y" / ".." / "x"}, CcbError)
    with pytest.raises(CcbError, match="a is an empty path"):
        check_outputs({"a": ""}, CcbError)


def test_an_estimate_with_a_good_out_and_json_writes_both(tmp_path):
    done = ccb("estimate", "insert", "--walkouts", "1", *KINEMATIC, "--out", "t.json",
               "--json", "s.json", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert {p.name for p in tmp_path.iterdir()} == {"t.json", "t.json.ckpt.jsonl", "s.json"}


# ---- what a hostile review found -----------------------------------------------------------


def test_a_regular_file_under_dev_is_replaced_not_appended(tmp_path):
    """Only devices, pipes and descriptor names are written through, wherever files live."""
    shm = Path("/dev/shm")
    if not shm.is_dir():
        pytest.skip("no /dev/shm here")
    path = shm / f"ccb-test-{os.getpid()}.json"
    try:
        atomic_write_text(path, "one\n")
        atomic_write_text(path, "two\n")
        assert path.read_text() == "two\n"
    finally:
        path.unlink(missing_ok=True)


def test_out_must_be_a_regular_file(tmp_path):
    refused(ccb("estimate", "insert", "--out", "/dev/null", cwd=tmp_path), "must be a regular file")


def test_an_output_that_is_an_input_is_refused(tmp_path):
    table = tmp_path / "t.json"
    table.write_text(
        (Path(ccb_module.__file__).parent / "data" / "estimates_insert.json").read_text()
    )
    (tmp_path / "hard.json").hardlink_to(table)
    for json_path in ("t.json", "./t.json", "hard.json"):
        done = ccb("assemble", "swivel_chair", "--estimates", "t.json", "--json", json_path,
                   cwd=tmp_path)  # fmt: skip
        refused(done, "--estimates t.json and --json are one file")
    scenario = tmp_path / "s.yaml"
    scenario.write_text("seed: 1\n")
    refused(ccb("station", "--scenario", "s.yaml", "--record", "s.yaml", cwd=tmp_path),
            "--scenario and --record are one file")  # fmt: skip


def test_hard_links_between_outputs_are_one_file(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    (tmp_path / "b.json").hardlink_to(tmp_path / "a.json")
    with pytest.raises(CcbError, match="are one file"):
        check_outputs({"--out": tmp_path / "a.json", "--json": tmp_path / "b.json"}, CcbError)


def test_long_names_and_link_loops_are_one_bounded_sentence(tmp_path):
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    line = refused(
        ccb("plan", "table", "--json", "loop/x.json", cwd=tmp_path), "cannot write --json"
    )
    long = "/".join(["d" * 200] * 25) + "/x.json"
    line = refused(ccb("plan", "table", "--json", long, cwd=tmp_path), "cannot write --json")
    assert len(line) <= 320


def test_a_non_utf8_output_name_is_one_sentence(tmp_path):
    name = os.fsencode(tmp_path) + b"/\xff\xfe.json"
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "plan", "table", "--json", name],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    refused(done, "is not UTF-8 text")


def test_an_unwritable_regular_file_is_found_before_the_work(tmp_path):
    """As root every file passes os.access; a file in a directory where nothing can be
    created (/proc/self) cannot be replaced atomically, and says so before any walkout."""
    started = time.monotonic()
    refused(ccb("estimate", "insert", *KINEMATIC, "--out", "t.json", "--json", "/proc/self/comm",
                cwd=tmp_path), "cannot write --json")  # fmt: skip
    assert time.monotonic() - started < 30 and not (tmp_path / "t.json").exists()


def test_the_probe_creates_no_directory(tmp_path):
    check_outputs({"a": tmp_path / "new" / "deeper" / "x.json"}, CcbError)
    assert not (tmp_path / "new").exists()


def test_a_full_stderr_keeps_the_exit_status(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    with open("/dev/full", "w") as full:
        done = subprocess.run(
            [sys.executable, "-m", "ccb.cli", "plan", "sofa"], stderr=full, timeout=120
        )
    assert done.returncode == 2
