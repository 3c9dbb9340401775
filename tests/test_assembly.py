"""Whole assemblies on the full dynamic station: plan, select, execute, recover, resume.

Each trial is a real Drake simulation (a chair about 6-10 s wall, a table about 15-30 s).
"""

import json
import os
import subprocess
import sys

import pytest

from ccb.basis import default_basis
from ccb.cli import main
from ccb.diagrams.assembly import Fault, run_trial
from ccb.diagrams.scenario import load_scenario
from ccb.diagrams.trials import run_trials
from ccb.errors import PlanningError
from ccb.estimates import default_estimates_path, load_estimates
from ccb.models.furniture import load_furniture
from ccb.pddl import plan

CHAIR_PLAN = [
    "(pick-up column)",
    "(insert column base)",
    "(pick-up seat)",
    "(insert seat column)",
]
TABLE_SEED = 0  # any seed: results/table_50.json assembles seeds 0 to 49


@pytest.fixture(scope="module")
def estimates():
    basis = default_basis()
    return load_estimates(basis, basis.connect_actions)


def events(trial) -> list[str]:
    return [text for _, text in trial["events"]]


def assert_assembled(trial, furniture: str) -> None:
    """Success, one connect record per connection, the last attempt of each successful."""
    spec = load_furniture(furniture)
    assert trial["success"], (trial["failure"], events(trial)[-8:])
    assert trial["failure"] is None
    assert sorted((c["part"], c["target"]) for c in trial["connects"]) == sorted(
        (c.part, c.target) for c in spec.connections
    )
    for c in trial["connects"]:
        assert c["attempts"] and c["attempts"][-1]["success"], c
        assert 0.0 <= c["p_hat"] <= 1.0
    assert events(trial)[-1] == "plan complete"


@pytest.fixture(scope="module")
def chair(estimates):
    return run_trial(load_scenario(furniture="swivel_chair", seed=0), estimates)


def test_swivel_chair_assembles(chair):
    assert_assembled(chair, "swivel_chair")
    assert chair["plan"] == CHAIR_PLAN
    for key in ("planning_s", "selection_s", "execution_s", "sim_s"):
        assert chair[key] > 0.0
    assert chair["sim_s"] < 400.0  # done, not timed out


def test_table_assembles(tmp_path):
    # Through the CLI in a subprocess: the plan order must not depend on the process (its
    # string hashing); ccb.pddl sorts pyperplan's operators for that.
    out = tmp_path / "table.json"
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "--quiet", "assemble", "table",
         "--seed", str(TABLE_SEED), "--json", str(out)],
        capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONHASHSEED": "7"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (trial,) = json.loads(out.read_text())["trials"]
    assert_assembled(trial, "table")
    assert len(trial["plan"]) == 8


def bump_and_check(trial) -> None:
    first = trial["connects"][0] if trial["connects"] else None
    assert first and first["attempts"], (trial["failure"], events(trial))
    assert not first["attempts"][0]["success"], first
    assert any(a["success"] for a in first["attempts"][1:]), first
    assert "connect failed" in " ".join(events(trial))
    assert_assembled(trial, "swivel_chair")


def test_a_bumped_part_fails_to_connect_and_the_retry_connects(estimates):
    trial = run_trial(
        load_scenario(furniture="swivel_chair", seed=0),
        estimates,
        faults=[Fault("connect", "bump", 0.05)],
    )
    bump_and_check(trial)


def test_a_bumped_attempt_starts_from_the_bumped_arm(tmp_path):
    # As the walkouts of `--starts ready --ready-noise 0.5` do, which its p̂ comes from: the
    # bump lands after the update that started the compose step, and the composition starts
    # again from it, rather than its first command pulling the arm back to the ready pose.
    out = tmp_path / "bumped.json"
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "--quiet", "assemble", "swivel_chair", "--trials", "1",
         "--seed", "100", "--bump", "0.5", "--json", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (trial,) = json.loads(out.read_text())["trials"]
    assert [f["kind"] for f in trial["faults"]] == ["bump", "bump"]
    for c in trial["connects"]:  # unbumped, a composition starts within 2 cm of the ready pose
        assert c["attempts"][0]["start_error_m"] > 0.1, c


def chair_with(estimates, *faults):
    return run_trial(load_scenario(furniture="swivel_chair", seed=0), estimates, faults=faults)


def test_a_part_dropped_in_transport_is_picked_up_again(estimates):
    # The seat lands flat, where a top-down grasp can take it again.
    trial = chair_with(estimates, Fault("(insert seat column) move ready", "drop"))
    log = events(trial)
    assert "seat left the hand" in log, log
    dropped = log.index("seat left the hand")
    assert "(pick-up seat) gripper_close" in log[dropped:], log
    assert_assembled(trial, "swivel_chair")


def test_a_dropped_part_that_falls_over_ends_in_a_reported_failure(estimates):
    # The column topples; a lying part has no top-down grasp, so the bounded pick-ups run out.
    trial = chair_with(estimates, Fault("(insert column base) move ready", "drop"))
    assert "column left the hand" in events(trial)
    assert not trial["success"]
    assert trial["failure"] == "column could not be picked up", trial["failure"]
    assert trial["sim_s"] < 400.0  # ended by the supervisor, not by the time-out


def test_a_part_knocked_out_of_place_is_grasped_where_it_now_is(estimates):
    # Knocked 4 cm while the gripper heads for its pre-grasp: the grasp's approach is planned
    # from the perceived pose when it starts, so it goes to the part's new place.
    knock = Fault("(pick-up seat) move pre_grasp", "knock", 0.04, part="seat")
    trial = chair_with(estimates, knock)
    assert [f["kind"] for f in trial["faults"]] == ["knock"]
    assert not any("closed on nothing" in e or "left the hand" in e for e in events(trial))
    assert_assembled(trial, "swivel_chair")


def test_a_grasp_that_closes_on_nothing_is_detected_and_retried(estimates):
    trial = chair_with(estimates, Fault("(pick-up seat) gripper_close", "knock", 0.10, part="seat"))
    log = events(trial)
    assert "the grasp closed on nothing (seat not at the fingers)" in log, log
    assert_assembled(trial, "swivel_chair")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def estimates_file(tmp_path, name, edit):
    """The shipped insert estimates, edited as text by `edit`."""
    path = tmp_path / name
    path.write_text(edit(default_estimates_path("insert").read_text()))
    return path


def other_basis(text: str) -> str:
    data = json.loads(text)
    data["basis_hash"] = "0" * len(data["basis_hash"])
    return json.dumps(data)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["sofa"], "unknown furniture 'sofa'"),
        (["swivel_chair", "--trials", "0"], "an integer in [1, 100000]"),
        (["swivel_chair", "--seed", "-1"], "non-negative"),
        (["swivel_chair", "--method", "guess"], "invalid choice"),
        (["swivel_chair", "--retry", "never"], "invalid choice"),
        (["swivel_chair", "--method", "online", "--estimates", "X"], "takes no --estimates"),
        (["swivel_chair", "--bump", "-0.1"], "a number in [0, 3.14159]"),
        (["swivel_chair", "--estimates", "/nonexistent.json"], "does not exist"),
        (["swivel_chair", "--estimates", "TRUNCATED"], "estimates file"),
        (["swivel_chair", "--estimates", "OTHER_BASIS"], "another basis"),
    ],
)
def test_bad_assemble_input_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    files = {
        "TRUNCATED": estimates_file(tmp_path, "cut.json", lambda t: t[: len(t) // 2]),
        "OTHER_BASIS": estimates_file(tmp_path, "other.json", other_basis),
    }
    args = [str(files.get(a, a)) for a in args]
    code, out, err = run(capsys, "--quiet", "assemble", *args, "--json", "x.json")
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "x.json").exists()
    assert not (tmp_path / "x.json.trials.jsonl").exists()  # failed before any trial


def test_bad_input_meets_the_user_without_a_traceback(tmp_path):
    path = estimates_file(tmp_path, "cut.json", lambda t: t[: len(t) // 3])
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "assemble", "swivel_chair", "--estimates", str(path)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_a_simulation_that_fails_is_one_line(tmp_path, monkeypatch, capsys):
    def crash(*args, **kwargs):
        raise RuntimeError("The Hessian of the momentum cost is NaN. The typical root cause...")

    monkeypatch.setattr("ccb.diagrams.assembly.run_trial", crash)
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "--quiet", "assemble", "swivel_chair")
    assert code == 2
    (run_dir,) = (tmp_path / "runs").iterdir()  # a fresh run directory, without --json
    assert err.strip().splitlines() == [
        "ccb: error: the simulation of trial seed 0 failed (The Hessian of the momentum cost "
        f"is NaN); the trials before it are in runs/{run_dir.name}/assemble.json.trials.jsonl"
    ]


def test_an_unsolvable_goal_is_a_planning_error():
    # Goal scenes only ever show the furniture's own connections, each of which can be
    # planned, so the unsolvable goal (the seat straight onto the base) is given directly.
    with pytest.raises(PlanningError, match="cannot be reached"):
        plan(load_furniture("swivel_chair"), goal=[("seat", "base")])


def test_online_selection_walks_out_every_composition_at_each_connect():
    report = run_trials("swivel_chair", 1, 0, method="online", progress=False)
    (trial,) = report["trials"]
    assert_assembled(trial, "swivel_chair")
    assert trial["method"] == "online"
    for c in trial["connects"]:
        assert c["composition"] in ("rot ◁ pos", "pos ◁ rot")
        assert 0.0 < c["selection_s"] < 30.0  # two dynamic walkouts, not a lookup
        assert 0.0 <= c["p_hat"] <= 1.0  # the chosen composition's online score
    assert trial["selection_s"] == pytest.approx(sum(c["selection_s"] for c in trial["connects"]))


def test_estimates_selection_is_timed_per_action(chair):
    for c in chair["connects"]:
        assert 0.0 < c["selection_s"] < 1e-3  # [s] a lookup
    assert chair["selection_s"] < 1e-3


def test_resume_runs_only_the_missing_trials(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = ["--quiet", "assemble", "swivel_chair", "--trials", "2", "--seed", "0"]
    args += ["--json", "x.json"]
    code, out, err = run(capsys, *args, "--record", "first.html")
    assert code == 0, err
    first = json.loads((tmp_path / "x.json").read_text())
    assert [t["seed"] for t in first["trials"]] == [0, 1]
    assert "recording" in first["trials"][0] and "recording" not in first["trials"][1]
    assert (tmp_path / "first.html").stat().st_size > 0
    assert [line.split(":")[0] for line in out.splitlines() if line.startswith("seed ")] == [
        "seed 0",
        "seed 1",
    ]
    for row in ("connect success rate", "task success rate", "mean planning time"):
        assert row in out
    assert set(first["summary"]) >= {
        "connect_success_rate", "task_success_rate", "planning_s", "selection_s",
        "execution_s", "sim_s",
    }  # fmt: skip
    for trial in first["trials"]:
        assert set(trial) >= {
            "seed", "plan", "connects", "success", "planning_s", "selection_s", "execution_s",
            "sim_s",
        }  # fmt: skip
        for c in trial["connects"]:
            assert set(c) >= {"action", "composition", "p_hat", "attempts"}
            assert all("success" in a for a in c["attempts"])

    # A kill after the first trial: its line is there, the second one is not.
    results = tmp_path / "x.json.trials.jsonl"
    header, trial0, trial1 = results.read_text().splitlines()
    assert json.loads(header)["furniture"] == "swivel_chair"
    assert json.loads(trial0)["seed"] == 0 and json.loads(trial1)["seed"] == 1
    results.write_text(header + "\n" + trial0 + "\n" + trial1[:40])  # and a torn last line

    code, out, err = run(capsys, *args, "--resume")
    assert code == 0, err
    second = json.loads((tmp_path / "x.json").read_text())
    assert [t["seed"] for t in second["trials"]] == [0, 1]
    assert second["trials"][0]["execution_s"] == first["trials"][0]["execution_s"]  # kept
    assert second["trials"][1]["execution_s"] != first["trials"][1]["execution_s"]  # re-run
    assert second["trials"][1]["success"] == first["trials"][1]["success"]
    assert len(results.read_text().splitlines()) == 3

    # The results of another run are refused, not mixed in.
    other = ["--quiet", "assemble", "swivel_chair", "--trials", "3", "--json", "x.json"]
    code, out, err = run(capsys, *other, "--resume")
    assert code == 2 and "belongs to another run (trials is 2 there, 3 here)" in err, err
