"""One command line: compose's start distributions, --quiet after any verb, --version, defaults
in every help, choices, the defaults a verb infers, assemble's run directories, and what
estimate says it ran."""

import argparse
import json
import re
import subprocess
import sys
from importlib.metadata import version

import pytest
from clitools import ccb, refused

from ccb.cli import build_parser, main

# The least each verb needs to parse.
VERBS = {
    "station": [],
    "compose": ["--composition", "pos ◁ rot"],
    "estimate": ["insert"],
    "plan": ["table"],
    "assemble": ["table"],
    "bench": [],
}
KINEMATIC = ["--fidelity", "kinematic", "--steps", "20", "--workers", "1", "--quiet"]


def verb_parsers() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


# ---- compose's starts --------------------------------------------------------------------


def test_compose_starts_ready_by_default_and_the_tours_first_example_meets(tmp_path):
    out = ccb("compose", "--composition", "pos ◁ rot", "--json", "c.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "seed 0): met after" in out.stdout
    run = json.loads((tmp_path / "c.json").read_text())
    assert (run["starts"], run["seed"], run["met"]) == ("ready", 0, True)


def test_a_uniform_start_that_ends_in_bad_progress_says_it_is_expected(tmp_path):
    out = ccb("compose", "--composition", "pos ◁ rot", "--starts", "uniform", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    line = out.stdout.strip().splitlines()[-1]
    found = re.search(
        r"bad progress \(expected from uniform starts: (\d+) of the shipped 500 "
        r"uniform walkouts of pos ◁ rot end so \((\d+)%\); --starts ready",
        line,
    )
    assert found, line
    assert round(int(found[1]) / 5) == int(found[2])  # the share it states is its count's


def test_the_readme_run_compose_call_meets():
    """The README's Python snippet's call, as written there."""
    from ccb.composition import Composition
    from ccb.diagrams.compose import run_compose
    from ccb.diagrams.scenario import Scenario

    run = run_compose(Scenario(seed=0), "insert", Composition.parse("rot ◁ pos"), steps=300)
    assert run["met"] and run["starts"] == "ready"


def test_run_compose_refuses_an_unknown_start_distribution():
    from ccb.diagrams.compose import run_compose
    from ccb.diagrams.scenario import Scenario
    from ccb.errors import ControllerError

    with pytest.raises(ControllerError, match="choose uniform or ready"):
        run_compose(Scenario(), "insert", "pos ◁ rot", starts="anywhere")


@pytest.mark.parametrize(("action", "piece"), [("screw", "table"), ("insert", "swivel_chair")])
def test_compose_picks_the_piece_whose_connections_use_the_action(monkeypatch, action, piece):
    seen = {}

    def fake(scenario, action, composition, basis, **kw):
        seen["furniture"] = scenario.furniture
        return {
            "met": True, "bad_progress": False, "potentials": {}, "composition": composition.label,
            "part": "p", "target": "t", "updates": 1, "sim_s": 0.0, "wall_s": 0.0,
        }  # fmt: skip

    monkeypatch.setattr("ccb.diagrams.compose.run_compose", fake)
    composition = "rot ◁ screw ◁ pos" if action == "screw" else "pos ◁ rot"
    assert main(["compose", "--action", action, "--composition", composition]) == 0
    assert seen["furniture"] == piece


# ---- one vocabulary ----------------------------------------------------------------------


@pytest.mark.parametrize("verb", VERBS)
def test_quiet_works_before_and_after_every_verb(verb):
    parser, args = build_parser(), VERBS[verb]
    assert parser.parse_args([verb, *args, "--quiet"]).quiet is True
    assert parser.parse_args(["--quiet", verb, *args]).quiet is True
    assert parser.parse_args([verb, *args]).quiet is False


def test_quiet_after_the_verb_on_the_command_line():
    out = ccb("plan", "table", "--quiet")
    assert out.returncode == 0 and "actions for table" in out.stdout, out.stderr


def test_version_prints_the_package_version():
    out = ccb("--version")
    assert (out.returncode, out.stdout) == (0, f"ccb {version('ccb')}\n")


@pytest.mark.parametrize("verb", VERBS)
def test_every_help_shows_its_defaults_once(verb):
    out = ccb(verb, "--help")
    assert out.returncode == 0, out.stderr
    options = re.sub(r"\s+", " ", out.stdout.split("options:", 1)[1])
    for action in verb_parsers()[verb]._actions:
        if action.default in (None, False, [], argparse.SUPPRESS) or not action.option_strings:
            continue
        flag = action.option_strings[-1]
        shown = re.search(rf" {flag} \S+ (.*?)(?= --[a-z]|$)", options).group(1)
        assert shown.count("default") == 1, f"{verb} {flag}: {shown}"
        assert not re.search(r"\(\d[\d.]*\) \(default", shown)  # not "(500) (default: 500)"


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["estimate", "insert", "--fidelity", "fast"], "--fidelity"),
        (["estimate", "insert", "--starts", "anywhere"], "--starts"),
        (["compose", "--composition", "pos ◁ rot", "--starts", "anywhere"], "--starts"),
    ],
)
def test_fidelity_and_starts_are_choices(args, flag):
    refused(ccb(*args), flag, "invalid choice", "'anywhere'" if "anywhere" in args else "'fast'")


# ---- estimate: what it ran -----------------------------------------------------------------


def test_online_runs_one_walkout_per_composition_and_says_so(tmp_path):
    from ccb.basis import default_basis
    from ccb.estimates import EstimateTable

    out = ccb(
        "estimate", "insert", "--method", "online", *KINEMATIC, "--out", "t.json", cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert "one walkout per composition, deterministic from one start" in out.stdout
    assert "2 walkouts in" in out.stdout and "[" not in out.stdout  # no interval
    table = EstimateTable.load(tmp_path / "t.json", default_basis(), "insert")
    assert [e.n for e in table.estimates] == [1, 1] and table.method == "online"
    refused(ccb("estimate", "insert", "--method", "online", "--walkouts", "5"), "drop --walkouts")


def test_pointwise_reports_updates():
    out = ccb("estimate", "insert", "--method", "pointwise", "--walkouts", "3", *KINEMATIC)
    assert out.returncode == 0, out.stderr
    last = out.stdout.strip().splitlines()[-1]
    assert last.startswith("6 updates in ") and "walkout" not in last


def test_resuming_a_finished_run_says_it_was_finished(tmp_path):
    args = ["estimate", "insert", "--walkouts", "2", *KINEMATIC, "--out", "t.json"]
    first = ccb(*args, cwd=tmp_path)
    assert first.returncode == 0 and "4 walkouts in" in first.stdout, first.stderr
    again = ccb(*args, "--resume", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    last = again.stdout.strip().splitlines()[-1]
    assert (
        last == "the run was already finished: its checkpoint holds all 4 walkouts; table: t.json"
    )


# ---- assemble: where it writes -------------------------------------------------------------


def fake_trial(scenario, *args, **kwargs) -> dict:
    return {
        "seed": scenario.seed, "success": True, "failure": None, "planning_s": 0.01,
        "selection_s": 0.0, "execution_s": 1.0, "sim_s": 2.0,
        "connects": [
            {"action": "(insert column base)", "p_hat": 0.5, "attempts": [{"success": True}]}
        ],
    }  # fmt: skip


def test_assemble_without_json_writes_a_fresh_run_directory_and_resumes_the_newest(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("ccb.diagrams.assembly.run_trial", fake_trial)
    printed = []
    for _ in range(2):
        assert main(["--quiet", "assemble", "swivel_chair"]) == 0
        printed.append(capsys.readouterr().out.strip().splitlines()[-1])
    runs = sorted((tmp_path / "runs").iterdir())
    assert len(runs) == 2 and not (tmp_path / "assemble.trials.jsonl").exists()
    for run, line in zip(runs, printed, strict=True):
        json_file = f"runs/{run.name}/assemble.json"
        assert line == f"results: {json_file} (trials: {json_file}.trials.jsonl)"
        assert json.loads((run / "assemble.json").read_text())["trials"][0]["seed"] == 0

    def no_trial(*args, **kwargs):
        raise AssertionError("a resumed finished run runs no trial")

    monkeypatch.setattr("ccb.diagrams.assembly.run_trial", no_trial)
    assert main(["--quiet", "assemble", "swivel_chair", "--resume"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == printed[-1]
    assert sorted((tmp_path / "runs").iterdir()) == runs


def test_assemble_resume_without_a_run_is_one_sentence(tmp_path):
    refused(ccb("assemble", "swivel_chair", "--resume", cwd=tmp_path), "no run in runs/")


# ---- a script without the main guard ------------------------------------------------------


def test_a_script_without_the_main_guard_is_told_to_add_it(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(
        "from ccb.diagrams.runner import estimate\n"
        '# the words of a guard in a comment are none: if __name__ == "__main__":\n'
        'estimate(None, "insert", n=2, fidelity="kinematic", steps=5, workers=2, progress=False)\n'
    )
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert out.returncode == 1
    last = out.stderr.strip().splitlines()[-1]
    assert f"re-running {script}" in last and 'add `if __name__ == "__main__":` around' in last
    assert "checkpoint" not in last
    assert out.stderr.count("Traceback") == 1  # the script's own, not one per worker
