"""Batched walkouts on local processes or a Dask cluster, and the estimators' entry point.

Work is the list of (composition, index) for index in range(n), cut into chunks of at most
`CHUNK` walkouts to amortise inter-process traffic. Every process (or Dask worker thread)
builds one `WalkoutWorker` per (config, basis) on its first chunk and reuses it, so its
diagrams and Simulators are built once per process (`run_chunk`).

Executors, by arguments:

- ``workers=1``: in this process;
- default: a `ProcessPoolExecutor` of ``workers`` (default: all cores) on the ``forkserver``
  start method. Drake is not fork-safe once used, and ``fork`` would copy this process; the
  fork server is a fresh interpreter that imports this module once and forks each worker
  from there, so workers start in milliseconds instead of re-importing Drake (``spawn``).
  The pool is kept for the next run with as many workers (`shutdown_pools` stops it), so
  its processes keep their workers and Simulators: starting a pool and building its workers
  costs about 1-3 s, a large part of a short run;
- ``client=`` a `dask.distributed.Client`, or ``scheduler="tcp://HOST:PORT"`` to connect to
  one (within `CONNECT_TIMEOUT`). Its workers need ``ccb`` installed.

Results never depend on the executor or the worker count: walkout ``index`` of composition
``label`` draws its start and goal from ``walkout_seed(seed, label, index)``, each walkout
resets its simulator fully, and results come back sorted by (composition order, index).
Only their wall time ``seconds`` differs from run to run.

A ``checkpoint`` is JSON lines (``ccb.estimators``): a header naming the run, then each
result as its chunk finishes, written by this process. ``resume=True`` skips the walkouts it
already holds and refuses a checkpoint of another run.

Scripts that use the process pool need the usual ``if __name__ == "__main__":`` guard: each
worker re-imports the main module, as with any non-fork start method.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from tqdm import tqdm

from ccb import malloc
from ccb.basis import CausalControlBasis, default_basis
from ccb.composition import Composition
from ccb.errors import CcbError, EstimatesError, ExecutionError
from ccb.estimates import EstimateTable, WalkoutResult, append_jsonl, walkout_seed
from ccb.estimators import (
    check_request,
    checkpoint_header,
    default_furniture,
    non_negative_int,
    pointwise_result,
    positive_int,
    probe_scheduler,
    resume_checkpoint,
    write_checkpoint_header,
)
from ccb.models.furniture import load_furniture
from ccb.stats import Outcome

from .walkout import WalkoutConfig, WalkoutWorker, connect_task

CHUNK = 10  # walkouts per chunk, at most: IPC costs < 2 %, a kill loses <= 10 per worker
CONNECT_TIMEOUT = 5.0  # [s] to reach a Dask scheduler
RUN_METHODS = ("walkout", "pointwise")

Start = tuple[list[float], list[float], list[list[float]]]  # q_start, q_goal [rad]; X_WT 4x4

# ---- the worker side ----------------------------------------------------------------------

_local = threading.local()  # one cache per thread: a WalkoutWorker is not thread-safe


def cached_worker(config: WalkoutConfig, basis_yaml: str | None = None) -> WalkoutWorker:
    """This thread's `WalkoutWorker` for (config, basis YAML; None = the default basis),
    built on first use and kept, with its diagrams and Simulators, for later chunks."""
    cache = _local.__dict__.setdefault("workers", {})
    key = (config, basis_yaml)
    if (worker := cache.get(key)) is None:
        if len(cache) >= 4:  # a long-lived Dask worker serving many runs
            cache.clear()
        basis = None if basis_yaml is None else CausalControlBasis.from_yaml(basis_yaml)
        worker = cache[key] = WalkoutWorker(config, basis)
    return worker


def run_chunk(
    config: WalkoutConfig,
    basis_yaml: str | None,
    method: str,
    seed: int,
    items: Sequence[tuple[str, int]],
    start: Start | None = None,
) -> list[WalkoutResult]:
    """Run the (composition label, index) ``items`` on this process's cached worker. Never
    raises for a walkout: its faults are ``failed`` results (building the worker may)."""
    worker = cached_worker(config, basis_yaml)
    if start is not None:
        q_start, q_goal, X_WT = start
        start = (np.asarray(q_start), np.asarray(q_goal), RigidTransform(np.asarray(X_WT)))
    if method == "pointwise":
        return [_pointwise(worker, label, index, seed) for label, index in items]
    return [worker.run(label, index, seed, start) for label, index in items]


def _pointwise(worker: WalkoutWorker, label: str, index: int, seed: int) -> WalkoutResult:
    started = time.perf_counter()
    wseed = walkout_seed(seed, label, index)
    try:
        p = worker.pointwise(label, index, seed)
    except Exception as e:  # as in WalkoutWorker.run: a fault is a failed result
        error = f"{type(e).__name__}: {e}".splitlines()[0]
        return WalkoutResult(
            label, index, wseed, Outcome.FAILED, math.nan, math.nan, 0,
            time.perf_counter() - started, error,
        )  # fmt: skip
    return pointwise_result(label, index, wseed, p, time.perf_counter() - started)


# ---- the runner ---------------------------------------------------------------------------


def run_walkouts(
    config: WalkoutConfig,
    compositions: Iterable[Composition | str],
    n: int,
    seed: int,
    *,
    method: str = "walkout",
    workers: int | None = None,
    client=None,
    scheduler: str | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    basis: CausalControlBasis | None = None,
    start: Start | None = None,
) -> list[WalkoutResult]:
    """``n`` walkouts of each composition, sorted by (composition order, index).

    ``method="pointwise"`` runs the paper's point-wise estimate instead: one controller update
    per sampled state, recorded as a ``partial`` result with φ(s) = 1, φ(s_T) = 1 − p and
    one update, so that its Eq. 1 score is the prediction p. ``start`` = (q_start, q_goal,
    X_WT) runs every walkout from that one state instead of sampling (online walkouts).
    """
    config = config.validate()
    if method not in RUN_METHODS:
        raise EstimatesError(f"unknown run method {method!r}; choose walkout or pointwise.")
    positive_int(n, "the number of walkouts")
    non_negative_int(seed, "the seed")
    if workers is not None:
        positive_int(workers, "workers")
    if (client is not None) + (scheduler is not None) + (workers is not None) > 1:
        raise ExecutionError(
            "choose one executor: local workers, a Dask client or a scheduler address."
        )
    if start is not None and method != "walkout":
        raise EstimatesError("a start state is only for walkouts (the online method).")
    labels = [Composition.parse(c).label for c in compositions]
    if not labels or len(set(labels)) != len(labels):
        raise EstimatesError(f"need distinct compositions to run, got {labels}.")
    start = _plain_start(start)
    basis_yaml = None if basis is None or basis.hash == default_basis().hash else basis.to_yaml()

    items = [(label, i) for label in labels for i in range(n)]
    done: dict[tuple[str, int], WalkoutResult] = {}
    if checkpoint is not None:
        header = checkpoint_header(
            basis_hash=(basis or default_basis()).hash, method=method, seed=seed, n=n,
            compositions=labels, config=asdict(config), start=start,
        )  # fmt: skip
        if resume:
            wanted = set(items)
            for r in resume_checkpoint(checkpoint, header):
                if (r.composition_label, r.index) in wanted:
                    done[r.composition_label, r.index] = r
        else:
            write_checkpoint_header(checkpoint, header)
    todo = [item for item in items if item not in done]

    chunks = _execute(config, basis_yaml, method, seed, todo, start, workers, client, scheduler)
    bar = tqdm(
        total=len(items), initial=len(done), disable=not progress, unit="walkout",
        desc=f"{config.action} {method} ({config.fidelity})", dynamic_ncols=True,
    )  # fmt: skip
    try:
        for results in chunks:
            for r in results:
                done[r.composition_label, r.index] = r
                if checkpoint is not None:
                    append_jsonl(checkpoint, r)
            bar.update(len(results))
    finally:
        chunks.close()  # stops the executor at once on an error or an interrupt
        bar.close()
    return [done[item] for item in items]


def _plain_start(start) -> Start | None:
    """(q_start, q_goal, X_WT) as plain lists (picklable, JSON for the checkpoint header)."""
    if start is None:
        return None
    try:
        q_start, q_goal, X_WT = start
        X = X_WT.GetAsMatrix4() if isinstance(X_WT, RigidTransform) else np.asarray(X_WT, float)
        q0, q1 = np.asarray(q_start, float), np.asarray(q_goal, float)
        if X.shape != (4, 4) or q0.shape != q1.shape or q0.ndim != 1:
            raise ValueError
    except (TypeError, ValueError):
        raise EstimatesError(
            "a start state is (q_start, q_goal, X_WT): two joint vectors and a pose."
        ) from None
    return q0.tolist(), q1.tolist(), X.tolist()


def _chunks(items: list, slots: int) -> list[list]:
    """About four chunks per slot for balance, each of at most CHUNK walkouts."""
    size = max(1, min(CHUNK, math.ceil(len(items) / (4 * slots))))
    return [items[i : i + size] for i in range(0, len(items), size)]


def _execute(config, basis_yaml, method, seed, todo, start, workers, client, scheduler):
    """Yield the result lists of the chunks of ``todo``, as they finish."""
    if not todo:
        return
    args = (config, basis_yaml, method, seed)
    if client is not None:
        yield from _on_dask(client, args, todo, start)
    elif scheduler is not None:
        yield from _on_scheduler(scheduler, args, todo, start)
    elif (workers := workers or os.cpu_count() or 1) == 1:
        for chunk in _chunks(todo, 1):
            yield run_chunk(*args, chunk, start)
    else:
        yield from _on_pool(workers, args, todo, start)


def _pool_context():
    """The forkserver start method, the fork server preloading this module (and Drake),
    its processes with malloc tuned for Drake (`ccb.malloc`)."""
    malloc.tune_children()
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([__name__])
    return context


_pools: dict[int, ProcessPoolExecutor] = {}  # by worker count, kept for the next run


def _pool(workers: int) -> ProcessPoolExecutor:
    """This process's pool of ``workers`` processes, started on first use and kept with the
    workers' cached diagrams, so the next run (another action, a bench repetition, online
    walkouts) skips starting processes and building Simulators. Processes start as chunks
    need them. `shutdown_pools` stops them; so does the interpreter's exit."""
    if (pool := _pools.get(workers)) is None:
        pool = _pools[workers] = ProcessPoolExecutor(workers, mp_context=_pool_context())
    return pool


def shutdown_pools() -> None:
    """Stop the kept process pools (their workers finish the chunks they hold)."""
    while _pools:
        _pools.popitem()[1].shutdown(cancel_futures=True)


def _on_pool(workers: int, args, todo, start) -> Iterator[list[WalkoutResult]]:
    chunks = _chunks(todo, workers)
    pool = _pool(workers)
    try:
        pending = {pool.submit(run_chunk, *args, chunk, start) for chunk in chunks}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield _result(future)
    except BrokenProcessPool:
        _pools.pop(workers, None)  # never reuse a broken pool
        raise ExecutionError(
            "a walkout worker process died; the walkouts finished so far are in the "
            "checkpoint, if any (resume to continue)."
        ) from None
    except BaseException:  # an error, an interrupt or close(): stop the workers now
        _pools.pop(workers, None)
        _terminate(pool)
        raise


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool at once. Its workers would otherwise finish the chunks already handed to
    them (seconds of dynamic walkouts) before an interrupted run could exit."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def _result(future) -> list[WalkoutResult]:
    """A chunk's results; a worker that could not even be built raises here."""
    try:
        return future.result()
    except (CcbError, BrokenProcessPool):
        raise
    except Exception as e:
        raise ExecutionError(f"a walkout worker failed: {type(e).__name__}: {e}") from e


def _on_scheduler(address: str, args, todo, start) -> Iterator[list[WalkoutResult]]:
    distributed = _distributed()
    try:
        scheme, location = distributed.comm.parse_address(address)
        if scheme in ("tcp", "tls"):
            distributed.comm.addressing.parse_host_port(location)
    except (ValueError, TypeError) as e:
        raise ExecutionError(
            f"{address!r} is not a Dask scheduler address (tcp://HOST:PORT): {e}."
        ) from None
    probe_scheduler(address, CONNECT_TIMEOUT)  # Client's timeout misses a silent peer
    try:
        client = distributed.Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise ExecutionError(
            f"cannot reach the Dask scheduler at {address!r} within {CONNECT_TIMEOUT:g} s "
            f"({type(e).__name__})."
        ) from None
    try:
        yield from _on_dask(client, args, todo, start)
    finally:
        client.close()


def _on_dask(client, args, todo, start) -> Iterator[list[WalkoutResult]]:
    distributed = _distributed()
    slots = max(1, sum(client.nthreads().values()))
    futures = [
        client.submit(run_chunk, *args, chunk, start, pure=False) for chunk in _chunks(todo, slots)
    ]
    try:
        for future in distributed.as_completed(futures):
            yield _result(future)
    finally:
        client.cancel(futures)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ExecutionError(
            "a Dask scheduler needs dask.distributed: pip install 'ccb[dask]'."
        ) from None
    return distributed


# ---- the estimators -----------------------------------------------------------------------


def estimate(
    basis: CausalControlBasis | None,
    action: str,
    *,
    method: str = "walkout",
    fidelity: str = "dynamic",
    n: int = 500,
    seed: int = 0,
    steps: int = 300,
    workers: int | None = None,
    client=None,
    scheduler: str | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    furniture: str | None = None,
    start: Start | None = None,
    starts: str = "uniform",
    ready_noise: float = WalkoutConfig.ready_noise,
    time_step: float | None = None,
) -> EstimateTable:
    """P̂ of every composition of ``action`` by ``method`` (see ``ccb.estimators``).

    - ``walkout``: ``n`` walkouts per composition from random (s, s'), at most ``steps``
      updates each (Eq. 1).
    - ``pointwise``: ``n`` sampled states per composition, one update each; the table
      records fidelity ``kinematic`` and ``steps`` 1, since that is what it computed.
    - ``online``: ``n`` walkouts of every composition from the one state ``start`` =
      (q_start, q_goal, X_WT) (default: sampled from ``seed``). A walkout is deterministic
      given its state, so the n walkouts of a composition agree and n = 1 suffices.

    ``starts``: the walkouts' start distribution, ``uniform`` (the paper's) or ``ready``
    (the supervisor's ready pose, each joint off by U[-ready_noise, ready_noise] [rad];
    see `WalkoutWorker.sample`). ``time_step`` [s]: the dynamic walkout plant's step (None:
    `WalkoutConfig`'s; it must divide the controller period; the table records it).
    ``basis`` None is the default basis. Furniture defaults: insert → swivel_chair, screw →
    table. Executors and checkpoints are those of `run_walkouts`.
    """
    basis = basis or default_basis()
    space = check_request(
        basis, action, method=method, n=n, steps=steps, seed=seed, workers=workers
    )
    config = WalkoutConfig(
        furniture=default_furniture(action, furniture), action=action, fidelity=fidelity,
        steps=steps, starts=starts, ready_noise=ready_noise,
        time_step=WalkoutConfig.time_step if time_step is None else time_step,
    ).validate()  # fmt: skip
    connect_task(load_furniture(config.furniture), action, config.part or None)  # fail early
    if start is not None and method != "online":
        raise EstimatesError("a start state is only for the online method.")
    if method == "pointwise":
        config = replace(config, fidelity="kinematic", steps=1)
    basis_yaml = None if basis.hash == default_basis().hash else basis.to_yaml()
    if method == "online" and start is None:
        start = cached_worker(config, basis_yaml).sample(np.random.default_rng(seed))
    results = run_walkouts(
        config, space, n, seed, method="pointwise" if method == "pointwise" else "walkout",
        workers=workers, client=client, scheduler=scheduler, checkpoint=checkpoint,
        resume=resume, progress=progress, basis=basis, start=start,
    )  # fmt: skip
    return EstimateTable.from_results(
        basis, action, results, method=method, fidelity=config.fidelity, steps=config.steps,
        seed=seed, starts=starts if starts == "uniform" else f"{starts} ±{ready_noise:g} rad",
        time_step=config.time_step if config.fidelity == "dynamic" else None,
    )  # fmt: skip
