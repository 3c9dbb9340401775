"""Load: thousands of walkouts on the process pool without memory growth in the workers.

Each pool worker builds its diagrams once and reuses one Simulator per composition, so a run of
2000 walkouts must peak at about the memory of a run of 200. The peak resident set (VmHWM) of
every worker process is read from /proc while the pool runs.

Outside the suite, the same measurement with dynamic walkouts:

    .venv/bin/python tests/test_load.py dynamic 200 2000
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import pytest

from ccb.diagrams.runner import run_walkouts
from ccb.diagrams.walkout import WalkoutConfig
from ccb.stats import Outcome

INSERT = ("pos ◁ rot", "rot ◁ pos")
# Short walkouts: what could leak is per walkout (a reset, a run, a result), not per update.
KINEMATIC = WalkoutConfig(fidelity="kinematic", steps=20)

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")


def _status_kb(pid: int, key: str) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


def _descendants(root: int) -> dict[int, int]:
    """pid -> parent pid of every live process below `root`."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                parents[int(entry.name)] = int(stat[stat.rindex(")") + 2 :].split()[1])
            except (OSError, ValueError):
                continue
    found, frontier = {}, {root}
    while frontier:
        frontier = {pid for pid, ppid in parents.items() if ppid in frontier} - set(found)
        found |= {pid: parents[pid] for pid in frontier}
    return found


class PeakRss:
    """Samples the peak RSS (VmHWM) of every descendant process, every `period` s."""

    def __init__(self, period: float = 0.1):
        self.period, self.peaks, self.parents = period, {}, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self) -> None:
        for pid, ppid in _descendants(os.getpid()).items():
            hwm = _status_kb(pid, "VmHWM")
            if hwm is not None:
                self.peaks[pid] = max(self.peaks.get(pid, 0), hwm)
                self.parents[pid] = ppid

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self._sample()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def workers(self) -> set[int]:
        """The pool's workers: forked by the fork server, so grandchildren of this process
        (the fork server and the resource tracker are its children)."""
        return {pid for pid, ppid in self.parents.items() if ppid != os.getpid()}


def measure(config: WalkoutConfig, n_total: int, workers: int = 2, seed: int = 0) -> dict:
    """Run `n_total` walkouts (split over INSERT) on a pool of `workers` processes; return the
    highest peak RSS of a worker [MB], how many workers were seen, and the wall time [s]."""
    started = time.perf_counter()
    with PeakRss() as rss:
        results = run_walkouts(
            config, INSERT, n_total // len(INSERT), seed, workers=workers, progress=False
        )
    wall = time.perf_counter() - started
    pool = rss.workers()
    return {
        "walkouts": len(results),
        "failed": sum(r.outcome is Outcome.FAILED for r in results),
        "workers_seen": len(pool),
        "worker_peak_mb": max(rss.peaks[pid] for pid in pool) / 1024 if pool else None,
        "wall_s": wall,
    }


def test_2000_walkouts_on_2_workers_do_not_grow_memory(capsys):
    small = measure(KINEMATIC, 200)
    large = measure(KINEMATIC, 2000)
    with capsys.disabled():
        print(
            f"\nkinematic walkouts, 2 workers: peak worker RSS {small['worker_peak_mb']:.0f} MB "
            f"at 200 ({small['wall_s']:.1f} s), {large['worker_peak_mb']:.0f} MB at 2000 "
            f"({large['wall_s']:.1f} s)"
        )
    for run in (small, large):
        assert run["failed"] == 0
        assert run["workers_seen"] >= 2, run  # the pool really ran on two processes
    assert small["walkouts"] == 200 and large["walkouts"] == 2000
    assert large["worker_peak_mb"] < 1.2 * small["worker_peak_mb"] + 50, (small, large)


if __name__ == "__main__":
    fidelity, *counts = sys.argv[1:] or ["dynamic", "200", "2000"]
    config = WalkoutConfig(fidelity=fidelity)
    for count in map(int, counts):
        print(f"{fidelity} {count}: {measure(config, count)}", flush=True)
