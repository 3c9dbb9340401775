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

A ``checkpoint`` is JSON lines (``ccb.estimators.open_checkpoint``): a header naming the run,
then each result as its chunk finishes, written by this process, which holds it locked for
the run. ``resume=True`` skips the walkouts it already holds and refuses a checkpoint of
another run, or one holding any walkout this run would not draw.

Scripts that use the process pool need the usual ``if __name__ == "__main__":`` guard: each
worker re-imports the main module, as with any non-fork start method.
"""

from __future__ import annotations

import ast
import ctypes
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, replace
from dataclasses import fields as dataclass_fields
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from tqdm import tqdm

from ccb import malloc
from ccb.basis import CausalControlBasis, default_basis
from ccb.composition import Composition, parse_entry
from ccb.errors import CcbError, EstimatesError, ExecutionError
from ccb.estimates import RECOVERY, EstimateTable, WalkoutResult, walkout_seed
from ccb.estimators import (
    MAX_WALKOUTS,
    MAX_WORKERS,
    EstimateRequest,
    checkpoint_header,
    default_furniture,
    non_negative_int,
    open_checkpoint,
    pointwise_result,
    positive_int,
    probe_scheduler,
)
from ccb.models.furniture import load_furniture
from ccb.stats import Outcome

from .scenario import Scenario
from .walkout import WalkoutConfig, WalkoutWorker, connect_task, is_walkout_fault

CHUNK = 10  # walkouts per chunk, at most: IPC costs < 2 %, a kill loses <= 10 per worker
CONNECT_TIMEOUT = 5.0  # [s] to reach a Dask scheduler
PR_SET_PDEATHSIG = 1  # prctl(2): the signal a Linux process gets when its parent exits
ROTATION_TOLERANCE = 1e-6  # the most |R^T R - I|, |det R - 1| and bottom-row error of a start X_WT
RUN_METHODS = ("walkout", "pointwise")

Start = tuple[list[float], list[float], list[list[float]]]  # q_start, q_goal [rad]; X_WT 4x4

# ---- the worker side ----------------------------------------------------------------------

_local = threading.local()  # one cache per thread: a WalkoutWorker is not thread-safe


def config_record(config: WalkoutConfig) -> dict:
    """`config` as a checkpoint header holds it: the furniture and the robot by name and
    fingerprint."""
    spec, robot = config.furniture, config.robot
    record = {
        **asdict(config),
        "furniture": {"name": spec.name, "sha256": spec.fingerprint},
        "robot": {"name": robot.name, "sha256": robot.fingerprint},
    }
    del record["plant"]  # the default, always (`run_walkouts`)
    if not record["obstacles"]:  # as the checkpoints of before obstacles hold it
        del record["obstacles"]
    return record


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
    paired: bool = False,
    policy=None,
) -> list[WalkoutResult]:
    """Run the (entry label, index) ``items`` on this process's cached worker, ``paired``
    (every entry's walkout i from one start) or not; the label `RECOVERY` runs `policy`'s
    recovery selector (`WalkoutWorker.run_recovery`). A walkout's numerical faults
    (`is_walkout_fault`) are ``failed`` results; anything else (a bug: ZeroDivisionError,
    TypeError, ...) raises, as building the worker may."""
    worker = cached_worker(config, basis_yaml)
    if start is not None:
        q_start, q_goal, X_WT = start
        start = (np.asarray(q_start), np.asarray(q_goal), RigidTransform(np.asarray(X_WT)))
    if method == "pointwise":
        return [_pointwise(worker, label, index, seed) for label, index in items]
    return [
        worker.run_recovery(index, seed, policy)
        if label == RECOVERY
        else worker.run(label, index, seed, start, paired=paired)
        for label, index in items
    ]


def _pointwise(worker: WalkoutWorker, label: str, index: int, seed: int) -> WalkoutResult:
    started = time.perf_counter()
    wseed = walkout_seed(seed, label, index)
    try:
        p = worker.pointwise(label, index, seed)
    except Exception as e:  # as in WalkoutWorker.run: a fault is a failed result, a bug raises
        if not is_walkout_fault(e):
            raise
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
    paired: bool = False,
    policy=None,
    indices: Mapping[str, Iterable[int]] | None = None,
) -> list[WalkoutResult]:
    """``n`` walkouts of each composition (or chain), sorted by (entry order, index).

    ``paired``: walkout i of every entry starts from the same (s, s'), drawn from i alone,
    so entries compare pair by pair (``ccb evaluate``). ``policy`` (with `paired`) adds
    the label `RECOVERY` to the entries: its walkout i runs the policy's recovery selector
    from pair i; the checkpoint header records the policy's ``fingerprint``.

    ``indices`` maps every composition's label to the indices (in [0, n)) to run of it now,
    instead of all n: the rounds of an adaptive estimate (``ccb.diagrams.adaptive``), which
    share one checkpoint whose header names n. ``progress`` may be a tqdm bar to update
    (and leave open) instead of True for a bar of this run's own.

    ``method="pointwise"`` runs the paper's point-wise estimate instead: one controller update
    per sampled state, recorded as a ``partial`` result with φ(s) = 1, φ(s_T) = 1 − p and
    one update, so that its Eq. 1 score is the prediction p. ``start`` = (q_start, q_goal,
    X_WT) runs every walkout from that one state instead of sampling (online walkouts).
    """
    config = config.validate()
    if not config.plant.default:
        raise EstimatesError(
            "walkout runs use the default walkout plant, which their tables assume; other "
            "plants are for the fidelity study (ccb fidelity)."
        )
    if method not in RUN_METHODS:
        raise EstimatesError(f"unknown run method {method!r}; choose walkout or pointwise.")
    n = positive_int(n, "the number of walkouts", MAX_WALKOUTS)
    seed = non_negative_int(seed, "the seed")
    if workers is not None:
        workers = positive_int(workers, "workers", MAX_WORKERS)
    if not isinstance(resume, bool):
        raise EstimatesError(f"resume must be True or False, not {resume!r}.")
    if checkpoint is not None and not isinstance(checkpoint, str | os.PathLike):
        raise EstimatesError(f"the checkpoint must be a path, not {checkpoint!r}.")
    if (client is not None) + (scheduler is not None) + (workers is not None) > 1:
        raise ExecutionError(
            "choose one executor: local workers, a Dask client or a scheduler address."
        )
    if client is not None:
        _check_client(client)
    if start is not None and method != "walkout":
        raise EstimatesError("a start state is only for walkouts (the online method).")
    labels = [c if c == RECOVERY else parse_entry(c).label for c in compositions]
    if (RECOVERY in labels) != (policy is not None) or (policy is not None and not paired):
        raise EstimatesError("the recovery selector runs with a policy, on paired walkouts.")
    if not labels or len(set(labels)) != len(labels):
        raise EstimatesError(f"need distinct compositions to run, got {labels}.")
    start = _plain_start(start, config.robot.arm(config.arm).num_joints)
    basis_yaml = None if basis is None or basis.hash == default_basis().hash else basis.to_yaml()

    items = [(label, i) for label in labels for i in range(n)]
    if indices is not None:  # some of them only: an adaptive round
        items = _indexed(indices, labels, n)
    done: dict[tuple[str, int], WalkoutResult] = {}
    log = None
    if checkpoint is not None:
        header = checkpoint_header(
            basis_hash=(basis or default_basis()).hash, method=method, seed=seed, n=n,
            compositions=labels, config=config_record(config), start=start,
        )  # fmt: skip
        if paired:  # absent otherwise: a checkpoint of before keeps its header
            header["paired"] = True
        if policy is not None:
            header["policy"] = policy.fingerprint()
        log, kept = open_checkpoint(checkpoint, header, resume)
        done = {(r.composition_label, r.index): r for r in kept}
    todo = [item for item in items if item not in done]

    try:
        extra = (start, paired, policy)
        chunks = _execute(config, basis_yaml, method, seed, todo, extra, workers, client, scheduler)
        bar = progress if isinstance(progress, tqdm) else tqdm(
            total=len(items), initial=len(items) - len(todo), disable=not progress,
            unit="update" if method == "pointwise" else "walkout",
            desc=f"{config.action} {method} ({config.fidelity})", dynamic_ncols=True,
        )  # fmt: skip
        try:
            for results in chunks:
                for r in results:
                    done[r.composition_label, r.index] = r
                    if log is not None:
                        log.append(r.to_dict())
                bar.update(len(results))
        finally:
            chunks.close()  # stops the executor at once on an error or an interrupt
            if bar is not progress:
                bar.close()
    finally:
        if log is not None:
            log.close()
    return [done[item] for item in items]


def _indexed(indices, labels: list[str], n: int) -> list[tuple[str, int]]:
    """The (label, index) items `indices` names, checked: every label once, each index an
    integer in [0, n) named once; sorted by (composition order, index)."""
    if not isinstance(indices, Mapping) or set(indices) != set(labels):
        raise EstimatesError(f"indices must map each composition ({', '.join(labels)}) to indices.")
    items = []
    for label in labels:
        what = f"a walkout index of '{label}'"
        if not isinstance(indices[label], Iterable) or isinstance(indices[label], str | bytes):
            raise EstimatesError(f"the indices of '{label}' must be a list of integers.")
        chosen = [non_negative_int(i, what, n - 1) for i in indices[label]]
        if len(set(chosen)) != len(chosen):
            raise EstimatesError(f"indices name a walkout of '{label}' twice.")
        items += [(label, i) for i in sorted(chosen)]
    return items


def _plain_start(start, dof: int) -> Start | None:
    """(q_start, q_goal, X_WT) as plain lists (picklable, JSON for the checkpoint header),
    checked: Drake ends the process on a non-finite joint position (a failed assertion is
    a SystemExit), and it takes any 4x4 as a pose, so a walkout from a non-rigid X_WT would
    be silently meaningless. `dof`: the walkout arm's joints."""
    if start is None:
        return None
    try:
        q_start, q_goal, X_WT = start
        X = X_WT.GetAsMatrix4() if isinstance(X_WT, RigidTransform) else np.asarray(X_WT, float)
        q0, q1 = np.asarray(q_start, float), np.asarray(q_goal, float)
        if X.shape != (4, 4) or q0.shape != (dof,) or q1.shape != (dof,):
            raise ValueError
    except (TypeError, ValueError):
        raise EstimatesError(
            f"a start state is (q_start, q_goal, X_WT): two vectors of {dof} joint positions "
            "[rad] and a 4x4 pose."
        ) from None
    if not (np.isfinite(q0).all() and np.isfinite(q1).all()):
        raise EstimatesError("a start state's joint positions must be finite [rad].")
    R = X[:3, :3]
    rigid = (
        np.isfinite(X).all()
        and np.abs(R.T @ R - np.eye(3)).max() <= ROTATION_TOLERANCE
        and abs(np.linalg.det(R) - 1.0) <= ROTATION_TOLERANCE  # not a reflection
        and np.abs(X[3] - (0.0, 0.0, 0.0, 1.0)).max() <= ROTATION_TOLERANCE  # not transposed
    )
    if not rigid:
        raise EstimatesError(
            "a start state's X_WT must be a finite rigid transform: a rotation orthonormal to "
            f"{ROTATION_TOLERANCE:g} and the bottom row 0 0 0 1."
        )
    return q0.tolist(), q1.tolist(), X.tolist()


def _chunks(items: list, slots: int) -> list[list]:
    """About four chunks per slot for balance, each of at most CHUNK walkouts."""
    size = max(1, min(CHUNK, math.ceil(len(items) / (4 * slots))))
    return [items[i : i + size] for i in range(0, len(items), size)]


def _execute(config, basis_yaml, method, seed, todo, extra, workers, client, scheduler):
    """Yield the result lists of the chunks of ``todo``, as they finish."""
    if not todo:
        return
    args = (config, basis_yaml, method, seed)
    if client is not None:
        yield from _on_dask(client, args, todo, extra)
    elif scheduler is not None:
        yield from _on_scheduler(scheduler, args, todo, extra)
    elif (workers := workers or os.cpu_count() or 1) == 1:
        for chunk in _chunks(todo, 1):
            yield _serial(run_chunk, *args, chunk, *extra)
    else:
        yield from _on_pool(workers, args, todo, extra)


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
    need them. `shutdown_pools` stops them; so does the interpreter's exit, and they end
    with this process however it ends (`_worker_start`)."""
    if (pool := _pools.get(workers)) is None:
        pool = _pools[workers] = ProcessPoolExecutor(
            workers, mp_context=_pool_context(), initializer=_worker_start
        )
    return pool


def _worker_start() -> None:
    """Each pool worker's initializer: the worker ends when the process that owns the pool
    does, however that ends (SIGKILL too). Else a worker (about 300 MB) would wait forever
    on its call queue, whose write end it holds itself, and keep the fork server alive: the
    server exits only once every holder of its liveness pipe, the workers too, closed it.

    - A daemon thread waits on the owner's sentinel, a pipe only the owner holds open, and
      ends the worker: any platform, either start method, but it needs the GIL.
    - Forked by the fork server on Linux, the worker also has the kernel SIGKILL it when the
      server exits (PR_SET_PDEATHSIG), even inside a long Drake call, and closes its copy
      of the server's liveness pipe (it starts no processes), so the server exits with the
      owner. PDEATHSIG is set first, so the server cannot exit before it holds.

    Ctrl-C signals the whole process group, and the owner stops its workers itself
    (`_on_pool`), so a worker ignores SIGINT rather than print a traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    owner = multiprocessing.parent_process()
    if owner is None:
        return
    if os.getppid() != owner.pid:  # the parent is the fork server
        _die_with_parent()
        _leave_forkserver()
    threading.Thread(target=_exit_with, args=(owner,), name="ccb-owner", daemon=True).start()


def _exit_with(owner) -> None:
    owner.join()  # returns once the owner's end of the sentinel pipe is closed: it exited
    os._exit(1)


def _die_with_parent() -> bool:
    """Have Linux SIGKILL this process when its parent exits; False where it cannot."""
    if sys.platform != "linux":
        return False
    try:
        return ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):  # no libc, or no prctl in it
        return False


def _leave_forkserver() -> None:
    """Close this worker's copy of the fork server's liveness pipe (see `_worker_start`)."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    fd = getattr(server, "_forkserver_alive_fd", None)  # private: absent, the thread still acts
    if isinstance(fd, int):
        server._forkserver_alive_fd = None
        try:
            os.close(fd)
        except OSError:
            pass


def shutdown_pools() -> None:
    """Stop the kept process pools (their workers finish the chunks they hold)."""
    while _pools:
        _pools.popitem()[1].shutdown(cancel_futures=True)


def _on_pool(workers: int, args, todo, extra) -> Iterator[list[WalkoutResult]]:
    if getattr(multiprocessing.current_process(), "_inheriting", False):
        # A worker process still starting, importing an unguarded main script that starts
        # walkouts: end it quietly (multiprocessing would print a traceback per worker); its
        # owner says why (`_unguarded_main`).
        os._exit(1)
    chunks = _chunks(todo, workers)
    pool = _pool(workers)
    try:
        pending = {pool.submit(run_chunk, *args, chunk, *extra) for chunk in chunks}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield _result(future)
    except BrokenProcessPool:
        _pools.pop(workers, None)  # never reuse a broken pool
        if (script := _unguarded_main()) is not None:
            raise ExecutionError(
                f"the walkout worker processes died re-running {script}, which starts walkouts "
                'as it is imported: add `if __name__ == "__main__":` around its top-level code '
                "(each worker process imports the main script)."
            ) from None
        raise ExecutionError(
            "a walkout worker process died; the walkouts finished so far are in the "
            "checkpoint, if any (resume to continue)."
        ) from None
    except BaseException:  # an error, an interrupt or close(): stop the workers now
        _pools.pop(workers, None)
        _terminate(pool)
        raise


def _unguarded_main() -> str | None:
    """The main script's path if it has no ``if __name__ == "__main__":`` guard, else None.
    A worker process of the pool imports the main script first (as with any non-fork start
    method); one without the guard starts walkouts again there, which multiprocessing
    refuses in a process still starting, and the worker dies."""
    path = getattr(sys.modules.get("__main__"), "__file__", None)
    if not path:  # an interactive session, `python -c`, a notebook: nothing to re-import
        return None
    try:
        tree = ast.parse(Path(path).read_text(encoding="utf-8", errors="replace"))
    except (OSError, SyntaxError, ValueError):
        return None
    return None if any(_is_main_guard(node) for node in tree.body) else path


def _is_main_guard(node) -> bool:
    """Whether a top-level statement is ``if __name__ == "__main__":`` (either way round;
    the same words in a comment or a string are not a guard)."""
    if not isinstance(node, ast.If) or not isinstance(test := node.test, ast.Compare):
        return False
    if len(test.ops) != 1 or not isinstance(test.ops[0], ast.Eq):
        return False
    sides = {ast.dump(side) for side in (test.left, *test.comparators)}
    return sides == {ast.dump(ast.Name("__name__", ast.Load())), ast.dump(ast.Constant("__main__"))}


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool at once. Its workers would otherwise finish the chunks already handed to
    them (seconds of dynamic walkouts) before an interrupted run could exit."""
    if hasattr(pool, "terminate_workers"):  # Python >= 3.14
        pool.terminate_workers()
        return
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        process.terminate()
    for process in processes:  # gone before this process drops the queues' semaphores, which
        process.join(timeout=2.0)  # a worker still starting would miss (a traceback) [s]
    pool.shutdown(wait=False, cancel_futures=True)


def _where(error: BaseException) -> str:
    """The walkout a worker's error names in its notes (`WalkoutWorker.run` adds them)."""
    notes = "; ".join(getattr(error, "__notes__", ()))
    return f" {notes}" if notes else ""


def _serial(run, *args) -> list[WalkoutResult]:
    """A chunk run in this process, its errors reported as `_result` reports a worker's."""
    try:
        return run(*args)
    except CcbError:
        raise
    except Exception as e:
        raise ExecutionError(f"a walkout worker failed{_where(e)}: {type(e).__name__}: {e}") from e


def _result(future) -> list[WalkoutResult]:
    """A chunk's results; a worker that could not even be built raises here."""
    try:
        return future.result()
    except (CcbError, BrokenProcessPool):
        raise
    except Exception as e:
        raise ExecutionError(f"a walkout worker failed{_where(e)}: {type(e).__name__}: {e}") from e


def _on_scheduler(address: str, args, todo, extra) -> Iterator[list[WalkoutResult]]:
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
        yield from _on_dask(client, args, todo, extra)
    except OSError as e:  # the scheduler went away: distributed's CommClosedError, timeouts
        raise ExecutionError(
            f"lost the Dask scheduler at {address!r} ({type(e).__name__}); the walkouts "
            "finished so far are in the checkpoint, if any (resume to continue)."
        ) from None
    finally:
        client.close()


def _on_dask(client, args, todo, extra) -> Iterator[list[WalkoutResult]]:
    distributed = _distributed()
    try:  # a cluster with no workers would hold the chunks forever
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
    except TimeoutError:
        raise ExecutionError(
            f"the Dask scheduler has no workers (none joined within {CONNECT_TIMEOUT:g} s); "
            "start some with `dask worker ADDRESS`."
        ) from None
    slots = max(1, sum(client.nthreads().values()))
    futures = [
        client.submit(run_chunk, *args, chunk, *extra, pure=False) for chunk in _chunks(todo, slots)
    ]
    try:  # this client's loop: as_completed would otherwise want a default client
        for future in distributed.as_completed(futures, loop=client.loop):
            yield _result(future)
    finally:
        client.cancel(futures)


def _check_client(client) -> None:
    """Refuse a ``client`` that is not a `dask.distributed.Client` before any work starts."""
    if isinstance(client, str | bytes | os.PathLike):
        raise ExecutionError(
            f"client= takes a dask.distributed.Client; for an address use scheduler={client!r}."
        )
    if not isinstance(client, _distributed().Client):
        raise ExecutionError(
            f"client= takes a dask.distributed.Client, not a {type(client).__name__}."
        )


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ExecutionError(
            "a Dask scheduler needs dask.distributed: pip install 'ccb[dask]'."
        ) from None
    return distributed


# ---- the estimators -----------------------------------------------------------------------


RUN_OPTIONS = (
    "workers", "client", "scheduler", "checkpoint", "resume", "progress", "scenario", "records",
)  # fmt: skip


def estimate(basis: CausalControlBasis | None, action: str, **options) -> EstimateTable:
    """`run_estimate` of ``EstimateRequest(action, ...)``: `options` are the request's fields
    (`ccb.estimators.EstimateRequest`) and `run_estimate`'s run options, by name."""
    fields = {f.name for f in dataclass_fields(EstimateRequest)}
    unknown = sorted(set(options) - fields - set(RUN_OPTIONS))
    if unknown:
        raise EstimatesError(f"unknown estimate option(s): {', '.join(unknown)}.")
    request = EstimateRequest(action, **{k: v for k, v in options.items() if k in fields})
    run = {k: v for k, v in options.items() if k in RUN_OPTIONS}
    return run_estimate(request, basis, **run)


def run_estimate(
    request: EstimateRequest,
    basis: CausalControlBasis | None = None,
    *,
    workers: int | None = None,
    client=None,
    scheduler: str | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    scenario: Scenario | None = None,
    records: Path | None = None,
) -> EstimateTable:
    """The estimate table `request` asks for (see `EstimateRequest`), from the walkouts of
    `run_walkouts` with its executors and checkpoints. ``basis`` None is the default basis.
    `records` (a path): also write the walkouts' training records there, each one's state
    and outcome (`ccb.conditioned.Records`, what ``ccb evaluate --train`` learns from).
    With ``request.adaptive`` the walkouts run in rounds (`ccb.diagrams.adaptive`) and the
    table records how they stopped.
    The walkouts run as `scenario` executes (`WalkoutConfig.from_scenario`: its composer
    settings, robot, arm and walkout settings; None: the defaults); the request's furniture path,
    else the scenario's, finds the piece. The workers receive its spec, not its name."""
    if not isinstance(request, EstimateRequest):
        raise EstimatesError(f"run_estimate takes an EstimateRequest, not {request!r}.")
    if scenario is not None and not isinstance(scenario, Scenario):
        raise EstimatesError(f"the scenario must be a Scenario or None, not {scenario!r}.")
    scenario = (Scenario() if scenario is None else scenario).validate()
    basis = default_basis() if basis is None else basis
    space = request.validate(basis, workers)
    r = request
    n, seed, steps = int(r.per_composition), int(r.seed), int(r.steps)
    ready_noise = float(r.ready_noise)
    path = r.furniture_path or scenario.furniture_path
    spec = load_furniture(default_furniture(r.action, r.furniture), path)
    step = {} if r.time_step is None else {"time_step": float(r.time_step)}
    config = WalkoutConfig.from_scenario(
        scenario, spec, r.action, fidelity=r.fidelity, steps=steps, starts=r.starts,
        ready_noise=ready_noise, obstacles=int(r.obstacles), **step,
    ).validate()  # fmt: skip
    connect_task(spec, r.action, config.part or None)  # fail early
    method, start = r.method, r.start
    if records is not None and method != "walkout":
        raise EstimatesError("training records come from walkouts (method walkout).")
    if method == "pointwise":
        config = replace(config, fidelity="kinematic", steps=1)
    basis_yaml = None if basis.hash == default_basis().hash else basis.to_yaml()
    if method == "online" and start is None:
        start = cached_worker(config, basis_yaml).sample(np.random.default_rng(seed))
    run = dict(
        workers=workers, client=client, scheduler=scheduler, checkpoint=checkpoint,
        resume=resume, progress=progress, basis=basis,
    )  # fmt: skip
    if r.adaptive is None:
        method_run = "pointwise" if method == "pointwise" else "walkout"
        results = run_walkouts(config, space, n, seed, method=method_run, start=start, **run)
        adaptive = None
    else:  # rounds of run_walkouts until the choice is made
        from .adaptive import run_adaptive  # it imports this module

        results, adaptive = run_adaptive(config, space, seed, r.adaptive, **run)
    starts = r.starts
    if records is not None:
        _save_records(records, results, config, basis, seed, method)
    return EstimateTable.from_results(
        basis, r.action, results, method=method, fidelity=config.fidelity, steps=config.steps,
        seed=seed, starts=starts if starts == "uniform" else f"{starts} ±{ready_noise:g} rad",
        time_step=config.time_step if config.fidelity == "dynamic" else None,
        robot=config.robot_arm, adaptive=adaptive, obstacles=config.obstacles,
    )  # fmt: skip


def _save_records(path, results, config: WalkoutConfig, basis, seed: int, method: str) -> None:
    """Write the walkouts' training records (`run_estimate`'s `records`) atomically."""
    from ccb.systems.kinematics import ArmKinematics

    from .evaluate import records_from_results

    kin = ArmKinematics(config.robot, config.arm)
    meta = {
        "action": config.action, "seed": seed, "robot": config.robot_arm,
        "basis_hash": basis.hash, "fidelity": config.fidelity, "steps": config.steps,
        "starts": config.starts, "time_step": config.time_step, "paired": False,
        "furniture": config.furniture.name,
        **({"obstacles": config.obstacles} if config.obstacles else {}),
    }  # fmt: skip
    records_from_results(results, kin.q_lo, kin.q_hi, meta).save(path)
