"""One writer per run log, and a resume that takes only its own run's records.

Two `ccb estimate` processes on one --out used to append to one checkpoint, the second
header replacing the first, so that --resume built a table partly from the other run's
walkouts. Now the second writer fails at once naming the first, and a resume checks every
record against the run: one that does not belong is an error, never data.
"""

import json
import os
import subprocess
import sys
import time

import pytest
from clitools import ccb, refused

from ccb.errors import EstimatesError, ExecutionError
from ccb.estimates import walkout_seed
from ccb.estimators import checkpoint_header, open_checkpoint, read_checkpoint
from ccb.io import RunLog, lock_path

KINEMATIC = ("--fidelity", "kinematic", "--steps", "40", "--workers", "1", "--quiet")


def header(seed=0, n=2):
    return checkpoint_header(
        basis_hash="abc", method="walkout", seed=seed, n=n, compositions=["pos ◁ rot"],
        config={"fidelity": "kinematic"},
    )  # fmt: skip


def record(seed=0, index=0, label="pos ◁ rot", **changes):
    r = {
        "composition_label": label, "index": index, "seed": walkout_seed(seed, label, index),
        "outcome": "met", "phi_start": 1.0, "phi_end": 0.0, "updates": 3, "seconds": 0.1,
        "error": None,
    }  # fmt: skip
    return {**r, **changes}


# ---- one writer ---------------------------------------------------------------------------


def test_a_second_writer_fails_at_once_naming_the_process_that_holds_the_run(tmp_path):
    out = tmp_path / "insert.json"
    with RunLog(out.with_name("insert.json.ckpt.jsonl"), header(), kind="checkpoint",
                error=EstimatesError, what="walkout checkpoint") as log:  # fmt: skip
        log.open()
        for extra in ((), ("--resume",)):
            done = ccb(
                "estimate", "insert", "--walkouts", "2", *KINEMATIC, "--out", str(out), *extra
            )
            line = refused(done)
            assert f"is in use by process {os.getpid()}" in line
        assert not out.exists()  # nothing was written by the refused run
    assert not lock_path(log.path).exists()  # closing removes the lock
    # the lock goes with its holder: the next writer gets it
    done = ccb("estimate", "insert", "--walkouts", "1", *KINEMATIC, "--out", str(out))
    assert done.returncode == 0, done.stderr


def test_two_ccb_processes_on_one_out_the_second_is_refused(tmp_path):
    out = tmp_path / "screw.json"
    # Enough walkouts that the first run outlasts the second's start (about 2 s) on a fast
    # host: 4 of each composition, 0.7 s in all, did not.
    n = 60
    args = ("estimate", "screw", "--walkouts", str(n), "--fidelity", "dynamic", "--workers", "1")
    first = subprocess.Popen(
        [sys.executable, "-m", "ccb.cli", *args, "--seed", "1", "--quiet", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        ckpt = out.with_name("screw.json.ckpt.jsonl")
        deadline = time.monotonic() + 120
        while not ckpt.exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert first.poll() is None, "the first run ended before the second could start"
        second = ccb(*args, "--seed", "0", "--quiet", "--out", str(out))
        assert f"is in use by process {first.pid}" in refused(second)
        assert first.wait(timeout=300) == 0, first.stderr.read()
    finally:
        first.kill()
        first.wait()
    held, walkouts = read_checkpoint(ckpt)
    assert held["seed"] == 1 and len(walkouts) == 6 * n  # the first run's, all of them
    assert all(w.seed == walkout_seed(1, w.composition_label, w.index) for w in walkouts)


def test_a_trials_file_in_use_is_refused_before_any_trial(tmp_path):
    results = tmp_path / "t.json.trials.jsonl"
    with RunLog(results, {"results": "x"}, kind="results", error=ExecutionError,
                what="trials file") as log:  # fmt: skip
        log.open()
        done = ccb("assemble", "table", "--quiet", "--json", str(tmp_path / "t.json"))
        assert f"is in use by process {os.getpid()}" in refused(done)


# ---- a resume takes only its own run's records ---------------------------------------------


def test_a_resume_refuses_walkouts_another_run_appended(tmp_path):
    """The mixed file two writers used to leave: one run's header, both runs' walkouts."""
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for path, seed in ((a, "1"), (b, "0")):
        done = ccb(
            "estimate", "insert", "--walkouts", "2", "--seed", seed, *KINEMATIC, "--out", str(path)
        )
        assert done.returncode == 0, done.stderr
    ckpt_a, ckpt_b = (p.with_name(p.name + ".ckpt.jsonl") for p in (a, b))
    lines_a, lines_b = ckpt_a.read_text().splitlines(), ckpt_b.read_text().splitlines()
    ckpt_a.write_text("\n".join([*lines_a[:3], *lines_b[1:3]]) + "\n")
    done = ccb("estimate", "insert", "--walkouts", "2", "--seed", "1", *KINEMATIC,
               "--out", str(a), "--resume")  # fmt: skip
    assert "line 4 belongs to another run" in refused(done)
    # the walkouts of this run alone resume
    ckpt_a.write_text("\n".join(lines_a[:3]) + "\n")
    done = ccb("estimate", "insert", "--walkouts", "2", "--seed", "1", *KINEMATIC,
               "--out", str(a), "--resume")  # fmt: skip
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (lambda r: {**r, "seed": r["seed"] + 1}, "has another run's seed"),
        (lambda r: {**r, "index": 7}, "is not one of this run's"),
        (lambda r: {**r, "composition_label": "rot ◁ pos"}, "is not one of this run's"),
        (lambda r: {**r, "outcome": "won"}, "walkout outcome .won. is unknown"),
    ],
)
def test_a_walkout_stamped_with_this_run_that_it_would_not_draw_is_refused(tmp_path, edit, problem):
    path = tmp_path / "c.jsonl"
    with open_checkpoint(path, header())[0] as log:
        log.append(record(index=0))
        log.append(edit(record(index=1)))
    with pytest.raises(EstimatesError, match="line 3: .*" + problem):
        open_checkpoint(path, header(), resume=True)


def test_a_walkout_twice_is_refused_and_a_clean_checkpoint_resumes(tmp_path):
    path = tmp_path / "c.jsonl"
    with open_checkpoint(path, header())[0] as log:
        log.append(record(index=1))
    log, kept = open_checkpoint(path, header(), resume=True)
    with log:
        assert [(w.composition_label, w.index) for w in kept] == [("pos ◁ rot", 1)]
        log.append(record(index=1))
    with pytest.raises(EstimatesError, match="appears twice"):
        open_checkpoint(path, header(), resume=True)


def test_an_older_checkpoint_format_is_refused_with_its_reason(tmp_path):
    path = tmp_path / "c.jsonl"
    old = {**header(), "checkpoint": "ccb walkout checkpoint 1"}
    path.write_text(json.dumps(old) + "\n" + json.dumps(record()) + "\n")
    with pytest.raises(EstimatesError, match="of another format"):
        open_checkpoint(path, header(), resume=True)


def test_a_trial_that_is_not_this_runs_is_refused_on_resume(tmp_path):
    from ccb.diagrams.trials import _trial_check

    path = tmp_path / "t.jsonl"
    head = {"results": "ccb-assembly-trials/2", "seed": 0, "trials": 2}
    with RunLog(path, head, kind="results", error=ExecutionError, what="trials file") as log:
        log.open()
        log.append(trial(1))
        log.append(trial(5))
    log = RunLog(path, head, kind="results", error=ExecutionError, what="trials file")
    with pytest.raises(ExecutionError, match="line 3: trial seed 5 is not one of this run's"):
        log.open(resume=True, check=_trial_check(path, [0, 1]))
    assert not lock_path(path).exists()  # a refused open releases its lock


def trial(seed: int, **changes) -> dict:
    """A trial row with the fields a resume reads back."""
    attempt = {"success": True, "composition": "pos ◁ rot"}
    connect = {"action": "(insert column base)", "p_hat": 0.97, "attempts": [attempt]}
    times = {"planning_s": 0.001, "selection_s": 1e-5, "execution_s": 9.0, "sim_s": 20.0}
    return {"seed": seed, "success": True, "failure": None, "connects": [connect], **times,
            **changes}  # fmt: skip


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"connects": None}, "has no list of 'connects'"),
        ({"success": "yes"}, "has no boolean 'success'"),
        ({"planning_s": "fast"}, "has no time 'planning_s'"),
        (
            {"connects": [{"action": "(x)", "p_hat": None, "attempts": [{"success": None}]}]},
            "attempts lack a boolean 'success'",
        ),  # fmt: skip
        ({"connects": [{"action": "(x)", "p_hat": 1.5, "attempts": []}]}, "p̂ outside"),
    ],
)
def test_a_trial_of_this_run_with_a_broken_row_is_refused_on_resume(tmp_path, changes, problem):
    from ccb.diagrams.trials import _trial_check

    path = tmp_path / "t.jsonl"
    head = {"results": "ccb-assembly-trials/2", "seed": 0, "trials": 1}
    with RunLog(path, head, kind="results", error=ExecutionError, what="trials file") as log:
        log.open()
        log.append(trial(0, **changes))
    with pytest.raises(ExecutionError, match=f"line 2: trial seed 0 .*{problem}"):
        RunLog(path, head, kind="results", error=ExecutionError, what="trials file").open(
            resume=True, check=_trial_check(path, [0])
        )


def test_nan_in_a_record_is_corruption(tmp_path):
    path = tmp_path / "c.jsonl"
    with open_checkpoint(path, header())[0] as log:
        log.append(record(index=0))
    path.write_text(path.read_text().replace('"phi_end": 0.0', '"phi_end": NaN'))
    with pytest.raises(EstimatesError, match="line 2 is corrupt"):
        open_checkpoint(path, header(), resume=True)


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"updates": -3}, "must be >= 0"),
        ({"phi_start": 1e308, "phi_end": -1e308}, "must be >= 0"),
        ({"error": "boom"}, "only a failed walkout carries an error"),
        ({"updates": 10**9}, "ran over T = 40 updates"),
    ],
)
def test_impossible_walkout_values_are_refused(tmp_path, changes, problem):
    path = tmp_path / "c.jsonl"
    head = {**header(), "config": {"fidelity": "kinematic", "steps": 40}}
    with open_checkpoint(path, head)[0] as log:
        log.append(record(index=0, **changes))
    with pytest.raises(EstimatesError, match=problem):
        open_checkpoint(path, head, resume=True)


# ---- the lock itself cannot be turned against the run ---------------------------------------


def test_two_names_of_one_log_share_one_lock(tmp_path):
    """A symlink to a checkpoint another run holds: the lock is beside the file itself."""
    real, alias = tmp_path / "a.json.ckpt.jsonl", tmp_path / "b.json.ckpt.jsonl"
    alias.symlink_to(real)
    with open_checkpoint(real, header())[0]:
        with pytest.raises(EstimatesError, match=f"is in use by process {os.getpid()}"):
            open_checkpoint(alias, header(seed=1))


def test_a_lock_that_is_a_link_is_refused_and_its_target_kept(tmp_path):
    precious = tmp_path / "p.txt"
    precious.write_text("precious\n")
    lock = tmp_path / "c.jsonl.lock"
    lock.symlink_to(precious)
    with pytest.raises(EstimatesError, match="it is a symbolic link"):
        open_checkpoint(tmp_path / "c.jsonl", header())
    assert precious.read_text() == "precious\n" and lock.is_symlink()


def test_a_lock_hard_linked_to_the_checkpoint_is_refused_and_the_checkpoint_kept(tmp_path):
    path = tmp_path / "c.jsonl"
    with open_checkpoint(path, header())[0] as log:
        log.append(record(index=0))
    kept = path.read_text()
    os.link(path, lock_path(path))
    with pytest.raises(EstimatesError, match="not a plain file of its own"):
        open_checkpoint(path, header(), resume=True)
    assert path.read_text() == kept
