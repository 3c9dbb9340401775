"""The estimators of P̂(s'|s, a), their input checks and their checkpoint files; Drake-free.

Three estimators share one interface, ``ccb.diagrams.runner.estimate``:

- ``walkout``: the paper's offline walkouts (Eq. 1), from random starts to random goals;
- ``pointwise``: the paper's offline point-wise estimate, one controller update per random
  state, scored ‖N(J_i)Δq_j‖ / ‖Δq_j‖;
- ``online``: walkouts of every composition from one given current state.

Where things live: the core never imports ``diagrams``, and running a walkout
needs Drake diagrams, so the entry point sits beside the runner in ``ccb.diagrams.runner``.
This module holds what needs no simulation, so the core and its tests use it cheaply: the
vocabulary, the input checks, the furniture defaults, how a point-wise prediction is
recorded as a walkout result, and the checkpoint header that makes ``--resume`` safe. Eq. 1
and the aggregation into an :class:`~ccb.estimates.EstimateTable` are in ``ccb.estimates``.
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ccb import __version__
from ccb.adaptive import Adaptive
from ccb.checks import is_integer, is_real
from ccb.controllers import CONTROLLER_KINDS
from ccb.errors import EstimatesError
from ccb.estimates import METHODS, PAIRED, WalkoutResult, walkout_from_record, walkout_seed
from ccb.io import RunLog, read_records
from ccb.settings import MAX_OBSTACLES
from ccb.stats import Outcome

if TYPE_CHECKING:
    from ccb.basis import CausalControlBasis
    from ccb.composition import Composition

DEFAULT_FURNITURE = {"insert": "swivel_chair", "screw": "table"}
# Bounds on a request, far above any real run and far below what exhausts memory or time.
DEFAULT_WALKOUTS = 500  # per composition, the paper's
MAX_WALKOUTS = 1_000_000  # per composition (the paper used 500)
MAX_STEPS = 100_000  # T, updates per walkout (the paper's is 300)
MAX_WORKERS = 1024  # local processes
MAX_SEED = 2**63 - 1
# 2: run ids; 3: the furniture by fingerprint; 4: the robot and arm by fingerprint
CHECKPOINT_FORMAT = "ccb walkout checkpoint 4"
DEFAULT_READY_NOISE = 0.02  # [rad] per joint, the ready starts' spread


@dataclass(frozen=True)
class EstimateRequest:
    """What to estimate: P̂ of every composition of `action` by `method`.

    - ``walkout``: `n` walkouts per composition from random (s, s'), at most `steps` updates
      each (Eq. 1).
    - ``pointwise``: `n` sampled states per composition, one update each; the table records
      fidelity ``kinematic`` and `steps` 1, since that is what it computed.
    - ``online``: one walkout of every composition from the one state `start` =
      (q_start, q_goal, X_WT) (default: sampled from `seed`). A walkout is deterministic
      given its state, so more would only repeat it: `n` is 1 or None.

    `n` None: `DEFAULT_WALKOUTS` (online: 1); `per_composition` is the number run.

    `adaptive` (walkouts only, with `n` None): stop each composition's walkouts once the
    choice is made, ε-best at its confidence (`ccb.adaptive`), at most its `max_walkouts`
    each, which `per_composition` then is.

    `starts`: the walkouts' start distribution, ``uniform`` (the paper's) or ``ready`` (the
    supervisor's ready pose, each joint off by U[-ready_noise, ready_noise] [rad]).
    `time_step` [s]: the dynamic walkout plant's step (None: `WalkoutConfig`'s; it must
    divide the controller period; the table records it). `furniture` names a piece on
    `furniture_path` (`ccb.models.furniture.furniture_dirs`; None: `DEFAULT_FURNITURE`).
    `recovery`: estimate the action's recovery chains (`basis.recovery_space`: its escape,
    then each composition) instead of its compositions; walkout method only.
    `obstacles`: K boxes placed across each walkout's path (`ccb.diagrams.obstacles`; the
    table records K, and each estimate its mean `collisions`).
    `validate` checks every field before anything is built.
    """

    action: str
    method: str = "walkout"
    fidelity: str = "dynamic"
    n: int | None = None  # walkouts (or sampled states) per composition
    seed: int = 0
    steps: int = 300  # T: controller updates per walkout, at most
    starts: str = "uniform"
    ready_noise: float = DEFAULT_READY_NOISE  # [rad]
    time_step: float | None = None  # [s]
    furniture: str | None = None
    furniture_path: tuple[str, ...] = ()
    start: Any = None  # online only: (q_start [rad], q_goal [rad], X_WT)
    recovery: bool = False  # walk out the action's recovery chains, not its compositions
    adaptive: Adaptive | None = None
    obstacles: int = 0  # K: clutter boxes per walkout

    @property
    def per_composition(self) -> int:
        """The walkouts (or sampled states) run per composition, at most: `n`, or its
        default, or the adaptive settings' `max_walkouts`."""
        if isinstance(self.adaptive, Adaptive):
            return self.adaptive.max_walkouts
        if self.n is None:
            return 1 if self.method == "online" else DEFAULT_WALKOUTS
        return self.n

    def validate(self, basis: CausalControlBasis, workers: int | None = None):
        """The action space of the request, or EstimatesError naming its first bad field."""
        if self.start is not None and self.method != "online":
            raise EstimatesError("a start state is only for the online method.")
        if self.adaptive is not None:
            if not isinstance(self.adaptive, Adaptive):
                raise EstimatesError(
                    f"adaptive must be an Adaptive or None, not {self.adaptive!r}."
                )
            if self.method != "walkout":
                raise EstimatesError(
                    f"an adaptive estimate stops walkouts once the choice is made: it is for the "
                    f"walkout method, not {self.method}."
                )
            if self.n is not None:
                raise EstimatesError(
                    "an adaptive estimate chooses each composition's walkouts: give its "
                    "max_walkouts, not n."
                )
            self.adaptive.validate()
        if self.method == "online" and self.n is not None and _integer(self.n) != 1:
            raise EstimatesError(
                "the online method runs one walkout per composition (it is deterministic "
                f"from its one start), not {self.n!r}."
            )
        space = check_request(
            basis, self.action, method=self.method, n=self.per_composition, steps=self.steps,
            seed=self.seed, workers=workers, time_step=self.time_step,
            ready_noise=self.ready_noise,
        )  # fmt: skip
        if isinstance(self.obstacles, bool) or not (
            isinstance(self.obstacles, numbers.Integral) and 0 <= self.obstacles <= MAX_OBSTACLES
        ):
            raise EstimatesError(
                f"obstacles must be an integer in [0, {MAX_OBSTACLES}], not {self.obstacles!r}."
            )
        if self.obstacles and self.method == "pointwise":
            raise EstimatesError("obstacles are placed in walkouts; the pointwise method has none.")
        if self.method == "pointwise" and any(
            getattr(CONTROLLER_KINDS.get(basis.controller(name).kind), "needs_witnesses", False)
            for name in basis.causal(self.action).controllers
        ):
            raise EstimatesError(
                "a pointwise prediction has no signed distances: estimate a composition with "
                "clearance by walkouts."
            )
        if not isinstance(self.recovery, bool):
            raise EstimatesError(f"recovery must be True or False, not {self.recovery!r}.")
        if not self.recovery:
            return space
        if self.method != "walkout":
            raise EstimatesError("recovery chains are estimated by walkouts (method walkout).")
        return recovery_space(basis, self.action)


def _integer(value: Any) -> int | None:
    """`value` as an int if it is an integer (numpy's too), never a bool; else None."""
    return int(value) if is_integer(value) else None


def positive_int(value: Any, what: str, high: int | None = None) -> int:
    """``value`` if it is an integer in [1, high], else EstimatesError naming ``what``."""
    number = _integer(value)
    if number is None or number < 1:
        raise EstimatesError(f"{what} must be a positive integer, not {value!r}.")
    if high is not None and number > high:
        raise EstimatesError(f"{what} must be at most {high}, not {number}.")
    return number


def non_negative_int(value: Any, what: str, high: int | None = MAX_SEED) -> int:
    """``value`` if it is an integer in [0, high], else EstimatesError naming ``what``."""
    number = _integer(value)
    if number is None or number < 0:
        raise EstimatesError(f"{what} must be a non-negative integer, not {value!r}.")
    if high is not None and number > high:
        raise EstimatesError(f"{what} must be at most {high}, not {number}.")
    return number


def real(value: Any, what: str, low: float, high: float) -> float:
    """``value`` if it is a real number in [low, high] (numpy's too; not a bool, a string or
    NaN), else EstimatesError naming ``what``."""
    if not is_real(value) or not low <= value <= high:
        raise EstimatesError(f"{what} must be a number in [{low:g}, {high:g}], not {value!r}.")
    return float(value)


def check_request(
    basis: CausalControlBasis,
    action: str,
    *,
    method: str,
    n: int,
    steps: int,
    seed: int,
    workers: int | None = None,
    time_step: float | None = None,
    ready_noise: float = 0.0,
) -> tuple[Composition, ...]:
    """Check an estimation request before anything is built; returns the action space.

    ``time_step`` [s] is the walkout plant's step (None: the default); ``ready_noise``
    [rad] is at most π, beyond which a joint's noise only wraps around."""
    from ccb.basis import CausalControlBasis

    if not isinstance(basis, CausalControlBasis):
        raise EstimatesError(f"the basis must be a CausalControlBasis or None, not {basis!r}.")
    if method not in METHODS:
        raise EstimatesError(f"unknown method {method!r}; choose {', '.join(METHODS)}.")
    positive_int(n, "the number of walkouts", MAX_WALKOUTS)
    positive_int(steps, "steps", MAX_STEPS)
    if workers is not None:
        positive_int(workers, "workers", MAX_WORKERS)
    non_negative_int(seed, "the seed")
    if time_step is not None:
        real(time_step, "the time step [s]", 0.0, math.inf)
    real(ready_noise, "the ready noise [rad]", 0.0, math.pi)
    if action not in basis.connect_actions:
        known = ", ".join(basis.connect_actions) or "none"
        raise EstimatesError(f"unknown connect action {action!r}; the basis has {known}.")
    return basis.action_space(action)


def recovery_space(basis: CausalControlBasis, action: str):
    """`basis.recovery_space(action)`, or EstimatesError when the action has no escape."""
    if not (chains := basis.recovery_space(action)):
        raise EstimatesError(
            f"'{action}' has no recovery chains: its causal graph names no escape controller."
        )
    return chains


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
# A checkpoint is a `ccb.io.RunLog`: a header record first, then one WalkoutResult per line,
# in the order walkouts finished, each stamped with the run's id. The header names the run
# (format, ccb version, basis hash, method, seed, n, compositions, the walkout configuration
# with its fidelity, starts and time step, and any given start state); a resumed run must
# match it exactly, and each walkout must be one this run draws (its composition, index and
# walkout seed), since the walkouts of another run would silently mix.


def checkpoint_path(out: str | Path) -> Path:
    """The checkpoint of the table written to `out`: beside it, ``<out>.ckpt.jsonl``."""
    out = Path(out)
    return out.with_name(out.name + ".ckpt.jsonl")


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


def open_checkpoint(
    path: str | Path, header: dict[str, Any], resume: bool = False
) -> tuple[RunLog, list[WalkoutResult]]:
    """The locked checkpoint of the run `header` names, and the walkouts it already holds
    (with `resume`; else it is started anew). Refused with EstimatesError: a checkpoint
    another process holds, one of another run (naming the first difference), and any walkout
    that is not this run's."""
    log = RunLog(path, header, kind="checkpoint", error=EstimatesError, what="walkout checkpoint")
    labels, seen = set(header["compositions"]), set()

    def check(record: dict, line: int) -> None:
        try:
            r = WalkoutResult.from_dict(record)
        except EstimatesError as e:
            raise EstimatesError(f"the walkout checkpoint {path}: line {line}: {e}") from None
        key = (r.composition_label, r.index)
        steps = (header.get("config") or {}).get("steps")
        if r.composition_label not in labels or not 0 <= r.index < header["n"]:
            problem = f"walkout {r.index} of '{r.composition_label}' is not one of this run's"
        elif r.seed != walkout_seed(
            header["seed"], PAIRED if header.get("paired") else r.composition_label, r.index
        ):
            problem = f"walkout {r.index} of '{r.composition_label}' has another run's seed"
        elif key in seen:
            problem = f"walkout {r.index} of '{r.composition_label}' appears twice"
        elif isinstance(steps, int) and r.updates > steps:
            problem = f"walkout {r.index} of '{r.composition_label}' ran over T = {steps} updates"
        else:
            seen.add(key)
            return
        raise EstimatesError(f"the walkout checkpoint {path}: line {line}: {problem}.")

    records = log.open(resume, check)
    return log, [walkout_from_record(r, path) for r in records]


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any] | None, list[WalkoutResult]]:
    """The header and walkouts of a checkpoint, without their run ids; (None, []) when it is
    missing or holds no complete line (see ``ccb.io.read_records``)."""
    header, records = read_records(
        path, EstimatesError, "walkout checkpoint", ("checkpoint", CHECKPOINT_FORMAT)
    )
    return header, [walkout_from_record(r, path) for r in records]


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
