"""The example files in examples/, used as the README uses them."""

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
    assert out.stdout.startswith("station stool (seed 3): 5 parts")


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
