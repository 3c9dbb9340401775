"""The command line: real runs, and one clear sentence with a non-zero exit on bad input."""

import json
import subprocess
import sys

import pytest


def ccb(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "ccb.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_station_runs_records_and_reports(tmp_path):
    out = ccb(
        "station", "--furniture", "table", "--seed", "2",
        "--record", str(tmp_path / "s.html"), "--json", str(tmp_path / "s.json"),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "s.json").read_text())
    assert set(report["parts"]) == {"top", "leg0", "leg1", "leg2", "leg3"}
    assert "grasp" in report["parts"]["leg0"]["frames"]
    assert report["arm_hold_error_rad"] < 1e-3
    html = (tmp_path / "s.html").read_text()
    assert len(html.encode()) < 10e6 and "<html" in html.lower()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["station", "--furniture", "sofa"], "unknown furniture 'sofa'"),
        (["station", "--seed", "-1"], "non-negative"),
        (["station", "--scenario", "/nonexistent.yaml"], "does not exist"),
        (["compose", "--composition", "pos ◁ pos"], "repeats"),
        (["compose", "--composition", "screw ◁ rot ◁ pos"], "does not allow"),
        (["compose", "--composition", "pos ◁ rot", "--steps", "0"], "an integer in [1, 100000]"),
        (["nosuchverb"], "invalid choice"),
    ],
)
def test_bad_input_is_one_sentence_and_exit_2(args, message):
    out = ccb(*args)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [("seed: [1, 2", "malformed"), ("plant_config: {time_step: 0.0}", "positive")],
)
def test_bad_scenario_files_are_one_sentence(tmp_path, yaml_text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    out = ccb("station", "--scenario", str(path))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert message in out.stderr
