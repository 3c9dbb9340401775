"""The example files in examples/, used as the README uses them."""

import json
from pathlib import Path

from clitools import ccb

from ccb.diagrams.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_the_example_scenario_sets_the_nested_settings():
    scenario = load_scenario(EXAMPLES / "scenario.yaml")
    assert (scenario.seed, scenario.furniture) == (3, "stool")
    assert scenario.supervisor.retry == "next"
    assert scenario.composer.formula == "task_priority"


def test_the_example_scenario_builds_its_station():
    out = ccb("station", "--scenario", str(EXAMPLES / "scenario.yaml"), "--duration", "0.05")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("station stool (seed 3, baxter): 5 parts")


def test_the_example_goal_scene_plans_the_legs_only():
    out = ccb("plan", "stool", "--goal-scene", str(EXAMPLES / "stool_legs_only.yaml"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1].startswith("6 actions for stool")
    assert "post" not in out.stdout.split("goal:")[1]


def test_a_bad_nested_setting_is_one_sentence(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("supervisor: {retry: again}\n")
    out = ccb("station", "--scenario", str(path))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "the scenario's supervisor settings: unknown retry 'again'" in out.stderr


def test_walkouts_by_default_run_as_the_default_scenario():
    """One source of every default: a walkout config from the default scenario is the
    default config, so the shipped tables are what `ccb estimate` makes."""
    from ccb.diagrams.scenario import Scenario
    from ccb.diagrams.walkout import WalkoutConfig
    from ccb.models.furniture import load_furniture

    spec = load_furniture("swivel_chair")
    assert WalkoutConfig.from_scenario(Scenario(), spec, "insert") == WalkoutConfig(spec, "insert")


def test_an_estimate_walks_out_with_its_scenario(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text("walkout: {time_step: 0.025, sample_tries: 500}\n")
    out = ccb(
        "estimate", "insert", "--scenario", str(scenario), "--walkouts", "1", "--steps", "2",
        "--workers", "1", "--quiet", "--out", str(tmp_path / "t.json"),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "t.json").read_text())["time_step"] == 0.025
    scenario.write_text("walkout: {sample_tries: 0}\n")
    out = ccb("estimate", "insert", "--scenario", str(scenario), "--walkouts", "1")
    assert out.returncode == 2 and "sample_tries must be a positive integer" in out.stderr


def test_the_clearance_basis_estimates_its_orderings_with_obstacles(tmp_path):
    out = tmp_path / "insert.json"
    done = ccb(
        "estimate", "insert", "--basis", str(EXAMPLES / "clearance_basis.yaml"), "--obstacles",
        "2", "--walkouts", "1", "--fidelity", "kinematic", "--out", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    table = json.loads(out.read_text())
    assert table["obstacles"] == 2
    orderings = {tuple(e["priority"]) for e in table["estimates"]}
    assert len(orderings) == 6 and all(set(p) == {"pos", "rot", "clearance"} for p in orderings)
