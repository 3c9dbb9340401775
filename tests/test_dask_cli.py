"""Walkouts on a real Dask cluster: `dask scheduler` and two `dask worker` processes on
loopback, `ccb estimate --scheduler` as a user runs it, and its table bit for bit that of
`--workers 1` except the wall times. No default Dask client exists anywhere here: the runner
must not rely on one."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ccb.diagrams.runner import estimate, run_walkouts
from ccb.diagrams.walkout import WalkoutConfig
from ccb.errors import ExecutionError

distributed = pytest.importorskip("distributed")

BIN = Path(sys.executable).parent  # the venv's `dask` executable sits beside its python
READY_TIMEOUT = 60.0  # [s] for the scheduler and both workers to come up on 2 busy cores
RUN_TIMEOUT = 120.0  # [s] per `ccb estimate`
WORKERS = 2
KINEMATIC = WalkoutConfig(fidelity="kinematic", steps=60)
INSERT = ("pos ◁ rot", "rot ◁ pos")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(processes: list[subprocess.Popen]) -> None:
    """SIGKILL each process group (a dask worker would take ~10 s to stop gracefully)."""
    for p in processes:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for p in processes:
        p.wait(timeout=10)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """The address of a running scheduler with WORKERS single-threaded workers."""
    if not (BIN / "dask").exists():
        pytest.skip(f"no dask executable in {BIN}")
    where = tmp_path_factory.mktemp("dask")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    commands = [
        [BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        *[[BIN / "dask", "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
           "--host", "127.0.0.1", "--memory-limit", "0", "--local-directory", str(where)]]
        * WORKERS,
    ]  # fmt: skip
    processes: list[subprocess.Popen] = []
    with open(where / "dask.log", "w") as log:
        try:
            for command in commands:
                processes.append(
                    subprocess.Popen(
                        command,
                        cwd=where,
                        stdout=log,
                        stderr=subprocess.STDOUT,
                        start_new_session=True,  # stop() kills the group
                    )
                )
            wait_until_ready(address, processes, where / "dask.log")
            yield address
        finally:
            stop(processes)


def wait_until_ready(address: str, processes: list[subprocess.Popen], log: Path) -> None:
    """Return once the scheduler answers and has WORKERS workers, within READY_TIMEOUT."""
    deadline = time.monotonic() + READY_TIMEOUT
    while True:  # the scheduler takes a few seconds to listen
        assert all(p.poll() is None for p in processes), log.read_text()
        try:
            client = distributed.Client(address, timeout=5, set_as_default=False)
            break
        except (OSError, TimeoutError):
            assert time.monotonic() < deadline, "the Dask scheduler never came up"
            time.sleep(0.2)
    try:
        client.wait_for_workers(WORKERS, timeout=max(1.0, deadline - time.monotonic()))
    finally:
        client.close()


def untimed(table: dict) -> dict:
    """A table without its wall times, the only fields that differ between executors."""
    assert all(isinstance(e.pop("seconds"), float) for e in table["estimates"])
    return table


def walkouts_of(checkpoint: Path) -> list[dict]:
    """A checkpoint's walkout records without their wall time, sorted."""
    records = [json.loads(line) for line in checkpoint.read_text().splitlines()[1:]]
    assert all(isinstance(r.pop("seconds"), float) for r in records)
    return sorted(records, key=lambda r: (r["composition_label"], r["index"]))


def ccb_estimate(cwd: Path, name: str, *args: str) -> dict:
    out = cwd / f"{name}.json"
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "--quiet", "estimate", *args, "--out", str(out)],
        cwd=cwd, capture_output=True, text=True, timeout=RUN_TIMEOUT,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    return json.loads(out.read_text())


@pytest.mark.parametrize(
    "run",
    [
        ("insert", "--walkouts", "2", "--fidelity", "kinematic", "--steps", "60"),
        ("screw", "--walkouts", "1", "--steps", "40", "--seed", "3"),  # dynamic, the issue's
    ],
    ids=["insert-kinematic", "screw-dynamic"],
)
def test_ccb_estimate_on_a_dask_scheduler_matches_one_local_worker(tmp_path, scheduler, run):
    on_dask = ccb_estimate(tmp_path, "dask", *run, "--scheduler", scheduler)
    local = ccb_estimate(tmp_path, "local", *run, "--workers", "1")
    walkouts = int(run[run.index("--walkouts") + 1])
    assert {e["n"] for e in on_dask["estimates"]} == {walkouts}
    assert untimed(on_dask) == untimed(local)
    # Each walkout too, from the checkpoints: the header, then one line a walkout, whose
    # order is that in which chunks finished.
    by_dask = walkouts_of(tmp_path / "dask.json.ckpt.jsonl")
    assert len(by_dask) == walkouts * len(on_dask["estimates"])
    assert by_dask == walkouts_of(tmp_path / "local.json.ckpt.jsonl")


def test_an_adaptive_estimate_on_a_dask_scheduler_matches_one_local_worker(tmp_path, scheduler):
    run = ("insert", "--adaptive", "--max-walkouts", "20", "--first", "10", "--batch", "5",
           "--fidelity", "kinematic", "--steps", "60")  # fmt: skip
    on_dask = ccb_estimate(tmp_path, "dask", *run, "--scheduler", scheduler)
    local = ccb_estimate(tmp_path, "local", *run, "--workers", "1")
    assert on_dask["adaptive"]["rounds"] >= 2  # a round after the first, on Dask too
    assert untimed(on_dask) == untimed(local)


def test_run_walkouts_on_a_scheduler_or_a_client_without_a_default_client(scheduler):
    with pytest.raises(ValueError, match="No clients found"):
        distributed.default_client()  # nothing here supplies one, as in the command line
    local = run_walkouts(KINEMATIC, INSERT, 3, 5, workers=1, progress=False)
    by_address = run_walkouts(KINEMATIC, INSERT, 3, 5, scheduler=scheduler, progress=False)
    with distributed.Client(scheduler, timeout=5, set_as_default=False) as client:
        by_client = run_walkouts(KINEMATIC, INSERT, 3, 5, client=client, progress=False)

    def plain(results):
        return [{**r.to_dict(), "seconds": None} for r in results]

    assert plain(by_address) == plain(local)
    assert plain(by_client) == plain(local)


@pytest.mark.parametrize(
    ("client", "message"),
    [
        ("tcp://127.0.0.1:8786", "for an address use scheduler='tcp://127.0.0.1:8786'"),
        (Path("scheduler.json"), "for an address use scheduler="),
        (object(), "takes a dask.distributed.Client, not a object"),
    ],
    ids=["address", "path", "object"],
)
def test_a_client_that_is_not_a_dask_client_is_one_typed_error(client, message):
    started = time.perf_counter()
    with pytest.raises(ExecutionError, match=message):
        run_walkouts(KINEMATIC, INSERT, 2, 0, client=client, progress=False)
    with pytest.raises(ExecutionError, match=message):
        estimate(None, "insert", n=2, fidelity="kinematic", client=client, progress=False)
    assert time.perf_counter() - started < 5  # refused before any walkout is built


def test_a_scheduler_without_workers_is_one_sentence_not_a_hang(tmp_path):
    if not (BIN / "dask").exists():
        pytest.skip(f"no dask executable in {BIN}")
    port = free_port()
    command = [BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
               "--no-dashboard"]  # fmt: skip
    with open(tmp_path / "dask.log", "w") as log:
        lone = subprocess.Popen(
            command, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            address = f"tcp://127.0.0.1:{port}"
            deadline = time.monotonic() + READY_TIMEOUT
            while True:
                try:
                    distributed.Client(address, timeout=5, set_as_default=False).close()
                    break
                except (OSError, TimeoutError):
                    assert time.monotonic() < deadline, "the Dask scheduler never came up"
                    time.sleep(0.2)
            done = subprocess.run(
                [sys.executable, "-m", "ccb.cli", "--quiet", "estimate", "insert", "--walkouts",
                 "1", "--fidelity", "kinematic", "--scheduler", address],
                cwd=tmp_path, capture_output=True, text=True, timeout=RUN_TIMEOUT,
            )  # fmt: skip
        finally:
            stop([lone])
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "ccb: error: the Dask scheduler has no workers (none joined within 5 s); start some "
        "with `dask worker ADDRESS`."
    ]
