"""The estimators of P̂(s'|s, a), their input checks and their checkpoint files; Drake-free.

Three estimators share one interface, ``ccb.diagrams.runner.estimate``:

- ``walkout``: the paper's offline walkouts (Eq. 1), from random starts to random goals;
- ``pointwise``: the paper's offline point-wise estimate, one controller update per random
  state, scored ‖N(J_i)Δq_j‖ / ‖Δq_j‖;
- ``online``: walkouts of every composition from one given current state.

Where things live: the core never imports ``diagrams`` (DESIGN §1), and running a walkout
needs Drake diagrams, so the entry point sits beside the runner in ``ccb.diagrams.runner``.
This module holds what needs no simulation, so the core and its tests use it cheaply: the
vocabulary, the input checks, the furniture defaults, how a point-wise prediction is
recorded as a walkout result, and the checkpoint header that makes ``--resume`` safe. Eq. 1
and the aggregation into an :class:`~ccb.estimates.EstimateTable` are in ``ccb.estimates``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ccb import __version__
from ccb.errors import EstimatesError
from ccb.estimates import WalkoutResult, walkout_from_record
from ccb.io import atomic_write_text, read_records
from ccb.stats import Outcome

if TYPE_CHECKING:
    from ccb.basis import CausalControlBasis
    from ccb.composition import Composition

METHODS = ("walkout", "pointwise", "online")
DEFAULT_FURNITURE = {"insert": "swivel_chair", "screw": "table"}
CHECKPOINT_FORMAT = "ccb walkout checkpoint 1"


def positive_int(value: Any, what: str) -> int:
    """``value`` if it is an integer >= 1, else EstimatesError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise EstimatesError(f"{what} must be a positive integer, not {value!r}.")
    return value


def non_negative_int(value: Any, what: str) -> int:
    """``value`` if it is an integer >= 0, else EstimatesError naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise EstimatesError(f"{what} must be a non-negative integer, not {value!r}.")
    return value


def check_request(
    basis: CausalControlBasis,
    action: str,
    *,
    method: str,
    n: int,
    steps: int,
    seed: int,
    workers: int | None = None,
) -> tuple[Composition, ...]:
    """Check an estimation request before anything is built; returns the action space."""
    if method not in METHODS:
        raise EstimatesError(f"unknown method {method!r}; choose {', '.join(METHODS)}.")
    positive_int(n, "the number of walkouts")
    positive_int(steps, "steps")
    if workers is not None:
        positive_int(workers, "workers")
    non_negative_int(seed, "the seed")
    if action not in basis.connect_actions:
        known = ", ".join(basis.connect_actions) or "none"
        raise EstimatesError(f"unknown connect action {action!r}; the basis has {known}.")
    return basis.action_space(action)


def default_furniture(action: str, furniture: str | None = None) -> str:
    """The furniture walkouts of ``action`` use: insert → swivel_chair, screw → table."""
    if furniture:
        return furniture
    try:
        return DEFAULT_FURNITURE[action]
    except KeyError:
        raise EstimatesError(f"no default furniture for {action!r}; name one.") from None


def pointwise_result(
    label: str, index: int, seed: int, prediction: float, seconds: float
) -> WalkoutResult:
    """A point-wise prediction p ∈ [0, 1] as a walkout result: outcome ``partial`` after one
    update, φ(s) = 1 and φ(s_T) = 1 − p, so its Eq. 1 score is exactly p and the estimate's
    mean, interval and file are the walkouts' own. A non-finite p is a failed result."""
    p = float(prediction)
    if not math.isfinite(p):
        return WalkoutResult(
            label, index, seed, Outcome.FAILED, math.nan, math.nan, 0, seconds,
            f"the point-wise prediction is {p}",
        )  # fmt: skip
    p = min(1.0, max(0.0, p))
    return WalkoutResult(label, index, seed, Outcome.PARTIAL, 1.0, 1.0 - p, 1, seconds)


# ---- checkpoints ------------------------------------------------------------------------
#
# A checkpoint is JSON lines: a header record first, then one WalkoutResult per line, in the
# order walkouts finished. The header names the run (format, ccb version, basis hash,
# method, seed, n, compositions, the walkout configuration and any given start state); a
# resumed run must match it exactly, since the walkouts of another run would silently mix.


def checkpoint_header(
    *,
    basis_hash: str,
    method: str,
    seed: int,
    n: int,
    compositions: list[str],
    config: dict[str, Any],
    start: Any = None,
) -> dict[str, Any]:
    """The header record of a run, as plain JSON data (tuples become lists)."""
    header = {
        "checkpoint": CHECKPOINT_FORMAT,
        "version": __version__,
        "basis_hash": basis_hash,
        "method": method,
        "seed": seed,
        "n": n,
        "compositions": list(compositions),
        "config": config,
        "start": start,
    }
    return json.loads(json.dumps(header, ensure_ascii=False, allow_nan=False))


def write_checkpoint_header(path: str | Path, header: dict[str, Any]) -> Path:
    """Start a checkpoint: the header line alone, replacing any file at ``path`` atomically."""
    try:
        return atomic_write_text(path, json.dumps(header, ensure_ascii=False) + "\n")
    except OSError as e:
        raise EstimatesError(f"cannot write checkpoint {path}: {e.strerror or e}.") from e


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any] | None, list[WalkoutResult]]:
    """The header and walkouts of a checkpoint; (None, []) when it is missing or holds no
    complete line (see ``ccb.io.read_records``)."""
    header, records = read_records(
        path, EstimatesError, "walkout checkpoint", ("checkpoint", CHECKPOINT_FORMAT)
    )
    return header, [walkout_from_record(r, path) for r in records]


def resume_checkpoint(path: str | Path, header: dict[str, Any]) -> list[WalkoutResult]:
    """The walkouts already in the checkpoint at ``path`` for the run that ``header`` names.
    A checkpoint of another run is refused (EstimatesError, naming the first difference);
    a missing or empty one is (re)started with ``header``."""
    found, results = read_checkpoint(path)
    if found is None:
        write_checkpoint_header(path, header)
        return []
    difference = _first_difference(found, header)
    if difference is not None:
        key, theirs, ours = difference
        raise EstimatesError(
            f"checkpoint {path} belongs to another run ({key} is {theirs!r} there, {ours!r} "
            f"here); run without --resume to start over."
        )
    return results


def _first_difference(a: Any, b: Any, key: str = "") -> tuple[str, Any, Any] | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in dict.fromkeys([*a, *b]):
            d = _first_difference(a.get(k), b.get(k), f"{key}.{k}" if key else k)
            if d is not None:
                return d
        return None
    return None if a == b else (key, a, b)


def probe_scheduler(address: str, timeout: float = 5.0) -> None:
    """Raise ExecutionError unless a Dask scheduler answers at ``address`` within ``timeout``.

    ``distributed.Client(address, timeout=...)`` honours its timeout when nothing listens, but
    waits forever on a peer that accepts the connection and never answers (another service on
    that port, a stopped process). This asks the scheduler for its identity under a hard
    deadline. Addresses that do not parse, and a missing ``distributed``, are left to the
    runner, which reports them."""
    import asyncio

    from ccb.errors import ExecutionError

    try:
        from distributed.comm import connect, parse_address
        from distributed.comm.addressing import parse_host_port

        scheme, location = parse_address(address)
        if scheme in ("tcp", "tls"):
            parse_host_port(location)
    except (ImportError, ValueError, TypeError):
        return

    async def identity():
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity"})
            return await comm.read()
        finally:
            comm.abort()

    try:
        reply = asyncio.run(asyncio.wait_for(identity(), timeout))
    except (OSError, TimeoutError) as e:
        why = "OSError" if isinstance(e, OSError) else "something listens there but does not answer"
        raise ExecutionError(
            f"cannot reach the Dask scheduler at {address!r} within {timeout:g} s ({why})."
        ) from None
    except Exception as e:  # a peer that answers with something else than Dask's protocol
        raise ExecutionError(
            f"{address!r} does not answer as a Dask scheduler ({type(e).__name__})."
        ) from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise ExecutionError(f"{address!r} answers, but not as a Dask scheduler.")
