"""The batched walkout runner, on real Drake: the same results on every executor, checkpoints
that resume to the same table, worker faults recorded as failed walkouts, quick errors."""

import json
import socket
import subprocess
import sys
import time

import pytest

from ccb.basis import default_basis
from ccb.diagrams.runner import cached_worker, estimate, run_walkouts
from ccb.diagrams.walkout import WalkoutConfig
from ccb.errors import CcbError, EstimatesError, ExecutionError
from ccb.estimates import EstimateTable, walkout_seed
from ccb.stats import Outcome

KINEMATIC = WalkoutConfig(fidelity="kinematic", steps=60)
DYNAMIC = WalkoutConfig(fidelity="dynamic", steps=40)
INSERT = ("pos ◁ rot", "rot ◁ pos")


def plain(results):
    """Results as data, without their wall time (the only field that varies run to run)."""
    return [{**r.to_dict(), "seconds": None} for r in results]


@pytest.fixture(scope="module")
def serial():
    return run_walkouts(KINEMATIC, INSERT, 6, 3, workers=1, progress=False)


def test_results_are_sorted_and_seeded(serial):
    assert [(r.composition_label, r.index) for r in serial] == [
        (c, i) for c in INSERT for i in range(6)
    ]
    assert all(r.seed == walkout_seed(3, r.composition_label, r.index) for r in serial)
    assert all(r.outcome is not Outcome.FAILED for r in serial)


@pytest.mark.parametrize("config", [KINEMATIC, DYNAMIC], ids=["kinematic", "dynamic"])
def test_in_process_and_process_pool_agree(config):
    # Two workers split the walkouts into other chunks, so each reused Simulator sees another
    # history: identical results show every walkout starts from a full reset.
    one = run_walkouts(config, INSERT, 5, 3, workers=1, progress=False)
    two = run_walkouts(config, INSERT, 5, 3, workers=2, progress=False)
    assert plain(one) == plain(two)


def test_dask_cluster_agrees(serial):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):  # fmt: skip
        by_client = run_walkouts(KINEMATIC, INSERT, 6, 3, client=client, progress=False)
        by_address = run_walkouts(
            KINEMATIC, INSERT, 6, 3, scheduler=cluster.scheduler_address, progress=False
        )
    assert plain(by_client) == plain(serial)
    assert plain(by_address) == plain(serial)


def test_resume_after_a_kill_gives_the_same_table(tmp_path):
    ckpt = tmp_path / "run.ckpt.jsonl"
    full = run_walkouts(KINEMATIC, INSERT, 8, 1, workers=1, checkpoint=ckpt, progress=False)
    header, *lines = ckpt.read_text().splitlines()
    assert json.loads(header)["n"] == 8 and len(lines) == 16
    kept = lines[:8]
    ckpt.write_text("\n".join([header, *kept, lines[8][:30]]))  # killed mid-line
    resumed = run_walkouts(
        KINEMATIC, INSERT, 8, 1, workers=2, checkpoint=ckpt, resume=True, progress=False
    )
    assert plain(resumed) == plain(full)
    kept_seconds = {
        (d["composition_label"], d["index"]): d["seconds"] for d in map(json.loads, kept)
    }
    assert all(r.seconds == kept_seconds[r.composition_label, r.index] for r in resumed[:8])
    assert len(ckpt.read_text().splitlines()) == 17  # the header and every walkout once

    def table(results):
        t = EstimateTable.from_results(
            default_basis(), "insert", results, method="walkout", fidelity="kinematic",
            steps=60, seed=1,
        )  # fmt: skip
        return [{**e.to_dict(), "seconds": None} for e in t.estimates]

    assert table(resumed) == table(full)
    again = run_walkouts(KINEMATIC, INSERT, 8, 1, checkpoint=ckpt, resume=True, progress=False)
    assert [r.seconds for r in again] == [r.seconds for r in resumed]  # nothing rerun


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    ckpt = tmp_path / "run.ckpt.jsonl"
    run_walkouts(KINEMATIC, INSERT, 2, 0, workers=1, checkpoint=ckpt, progress=False)
    with pytest.raises(EstimatesError, match="another run .seed is 0 there, 1 here"):
        run_walkouts(KINEMATIC, INSERT, 2, 1, workers=1, checkpoint=ckpt, resume=True)
    other = WalkoutConfig(fidelity="kinematic", steps=50)
    with pytest.raises(EstimatesError, match="config.steps is 60 there, 50 here"):
        run_walkouts(other, INSERT, 2, 0, workers=1, checkpoint=ckpt, resume=True)
    with pytest.raises(EstimatesError, match="n is 2 there, 3 here"):
        run_walkouts(KINEMATIC, INSERT, 3, 0, workers=1, checkpoint=ckpt, resume=True)
    (tmp_path / "not.jsonl").write_text('{"a": 1}\n')
    with pytest.raises(EstimatesError, match="not a ccb walkout checkpoint"):
        run_walkouts(KINEMATIC, INSERT, 2, 0, checkpoint=tmp_path / "not.jsonl", resume=True)


def test_a_fault_inside_a_worker_is_a_failed_walkout_and_the_run_goes_on():
    # 'pos ◁ screw' parses, but screw is not an insert controller: the worker process finds
    # out when it runs the walkout, records it as failed with its seed, and carries on.
    results = run_walkouts(KINEMATIC, ["pos ◁ rot", "pos ◁ screw"], 3, 0, workers=2)
    bad = [r for r in results if r.composition_label == "pos ◁ screw"]
    good = [r for r in results if r.composition_label == "pos ◁ rot"]
    assert len(bad) == len(good) == 3
    assert all(r.outcome is Outcome.FAILED and "does not allow" in r.error for r in bad)
    assert [r.seed for r in bad] == [walkout_seed(0, "pos ◁ screw", i) for i in range(3)]
    assert all(r.outcome is not Outcome.FAILED and r.error is None for r in good)


def test_pointwise_results_score_the_prediction():
    results = run_walkouts(KINEMATIC, INSERT, 3, 0, method="pointwise", workers=1)
    worker = cached_worker(KINEMATIC)
    for r in results:
        assert r.outcome is Outcome.PARTIAL and r.updates == 1
        assert r.score == pytest.approx(worker.pointwise(r.composition_label, r.index, 0))


def test_an_unreachable_scheduler_fails_fast_in_one_line(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    started = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "estimate", "insert", "--walkouts", "2", "--quiet",
         "--scheduler", f"tcp://127.0.0.1:{port}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert time.perf_counter() - started < 15
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "cannot reach the Dask scheduler" in out.stderr


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"n": 0}, EstimatesError, "positive"),
        ({"seed": -1}, EstimatesError, "non-negative"),
        ({"workers": 0}, EstimatesError, "positive"),
        ({"method": "online"}, EstimatesError, "walkout or pointwise"),
        ({"client": object(), "scheduler": "tcp://127.0.0.1:1"}, ExecutionError, "one executor"),
        ({"compositions": ["pos ◁ rot", "pos <| rot"]}, EstimatesError, "distinct"),
        ({"scheduler": "nowhere"}, ExecutionError, "not a Dask scheduler address"),
    ],
)
def test_bad_runner_arguments(kwargs, error, message):
    args = {"compositions": INSERT, "n": 2, "seed": 0, "progress": False, **kwargs}
    with pytest.raises(error, match=message):
        run_walkouts(KINEMATIC, **args)
    assert issubclass(error, CcbError)


def test_a_table_records_its_walkout_plant_step():
    basis = default_basis()
    dynamic = estimate(basis, "insert", n=1, seed=0, workers=1, progress=False, time_step=0.01)
    kinematic = estimate(basis, "insert", fidelity="kinematic", n=1, workers=1, progress=False)
    assert dynamic.time_step == 0.01 and kinematic.time_step is None
    assert estimate(basis, "insert", n=1, workers=1, progress=False).time_step == 0.05
