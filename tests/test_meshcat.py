"""Live Meshcat: `--meshcat` shows a run in a served view and keeps it open until Enter or
Ctrl-C; the API's `meshcat=` draws into the caller's Meshcat, paced by `realtime_rate`."""

import signal
import subprocess
import sys
import urllib.request

import pytest
from clitools import ccb, refused
from pydrake.geometry import Meshcat

from ccb.diagrams.assembly import run_trial
from ccb.diagrams.compose import run_compose
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.station import run_station
from ccb.diagrams.trials import run_trials
from ccb.errors import ScenarioError

STATION = ["station", "--meshcat", "--duration", "0.05"]


def url_of(stdout: str) -> str:
    """The URL of the one "Meshcat: URL" line, alone on its line."""
    (line,) = [s for s in stdout.splitlines() if s.startswith("Meshcat: ")]
    url = line.removeprefix("Meshcat: ")
    assert url.startswith("http://") and " " not in url, line
    return url


def test_station_meshcat_with_stdin_closed_ends_at_once_and_still_records(tmp_path):
    html = tmp_path / "station.html"
    out = ccb(*STATION, "--record", str(html), stdin=subprocess.DEVNULL, timeout=120)
    assert out.returncode == 0, out.stderr
    url_of(out.stdout)
    assert "listening" not in out.stderr  # Drake's own line, which landed inside the bar
    assert html.stat().st_size > 1e5  # a real recording beside the live view


def _interruptible() -> None:
    """Ctrl-C's default in the child, as from a terminal: a test run started in the background
    inherits SIGINT ignored, which ccb keeps (as it keeps nohup's)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_station() -> tuple[subprocess.Popen, str]:
    """`ccb station --meshcat` waiting on its stdin (a pipe), and its URL."""
    process = subprocess.Popen(
        [sys.executable, "-m", "ccb.cli", *STATION], stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible,
    )  # fmt: skip
    lines = []
    for line in process.stdout:  # up to the prompt: the run is over, the server still up
        lines.append(line)
        if line.startswith("Meshcat stays open"):
            return process, url_of("".join(lines))
    process.kill()
    raise AssertionError(f"no prompt in {lines}: {process.communicate()[1]}")


def test_the_url_serves_until_stdin_ends():
    process, url = start_station()
    try:
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read().lower()
        assert process.poll() is None  # still serving, waiting for Enter
        out, err = process.communicate("\n", timeout=60)  # Enter
    finally:
        process.kill()
    assert process.returncode == 0, err


def test_ctrl_c_while_serving_says_one_line_and_exits_130():
    process, _ = start_station()
    try:
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 128 + signal.SIGINT
    assert err.strip().splitlines() == ["ccb: interrupted"], err


def test_rate_without_meshcat_is_refused():
    refused(ccb("station", "--rate", "2", "--duration", "0.05"), "--rate", "--meshcat")
    refused(ccb("compose", "--composition", "pos ◁ rot", "--meshcat", "--rate", "-1"), "--rate")
    refused(ccb("assemble", "swivel_chair", "--rate", "1"), "--rate", "--meshcat")


def test_run_compose_draws_the_robot_and_the_parts_into_the_callers_meshcat():
    meshcat = Meshcat()
    assert not meshcat.HasPath("/drake/visual/baxter")
    result = run_compose(Scenario(seed=0), "insert", "pos ◁ rot", steps=3, meshcat=meshcat)
    assert result["updates"] >= 1
    assert meshcat.HasPath("/drake/visual/baxter")
    assert meshcat.HasPath("/drake/visual/swivel_chair/column")


def test_realtime_rate_paces_the_simulation():
    # 0.5 s simulated at a quarter of real time: at least 2 s of wall time.
    report = run_station(Scenario(), duration=0.5, meshcat=Meshcat(), realtime_rate=0.25)
    assert report["sim_wall_s"] >= 0.95 * 0.5 / 0.25, report["sim_wall_s"]


@pytest.mark.parametrize("bad", [5, "http://localhost:7000", object()])
def test_a_bad_meshcat_is_refused_in_one_sentence(bad):
    with pytest.raises(ScenarioError, match="meshcat must be a pydrake Meshcat or None") as e:
        run_compose(Scenario(), "insert", "pos ◁ rot", steps=3, meshcat=bad)
    assert str(e.value).count(". ") == 0 and "\n" not in str(e.value)
    with pytest.raises(ScenarioError, match="meshcat must be"):
        run_station(Scenario(), duration=0.05, meshcat=bad)
    with pytest.raises(ScenarioError, match="meshcat must be"):
        run_trial(Scenario(), {}, meshcat=bad)
    with pytest.raises(ScenarioError, match="meshcat must be"):
        run_trials("swivel_chair", 1, 0, meshcat=bad, progress=False)


@pytest.mark.parametrize("rate", [-1.0, float("nan"), "fast", True])
def test_a_bad_realtime_rate_is_refused(rate):
    with pytest.raises(ScenarioError, match="realtime rate must be a non-negative number"):
        run_station(Scenario(), duration=0.05, meshcat=Meshcat(), realtime_rate=rate)


def test_compose_shows_the_url_before_any_work():
    out = ccb("compose", "--composition", "pos ◁ rot", "--steps", "3", "--meshcat",
              stdin=subprocess.DEVNULL)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == f"Meshcat: {url_of(out.stdout)}"
    assert "http://" not in out.stderr
