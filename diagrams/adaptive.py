"""The adaptive estimate's loop: rounds of `run_walkouts` until the choice is made.

`run_adaptive` asks `ccb.adaptive.next_round` for each round and runs just the walkouts it
names, each composition's indices continuing from the ones it has, so no walkout is run
twice. The rounds are a function of the scores alone, and each walkout of its
(seed, composition, index), so the walkouts and the table are the same for any executor and
worker count, and a resumed run takes the same rounds.

One checkpoint holds the whole run. Its header's n is the most walkouts a composition may
get (``max_walkouts``), so every index the run may draw is one of that run's; the first
round opens it as the caller asks (resumed or anew), each later round resumes it. On
``resume`` every round takes the walkouts the checkpoint already holds and runs only the
missing ones. Between rounds the checkpoint's lock is released and taken again.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from tqdm import tqdm

from ccb.adaptive import RULE, Adaptive, Stop, next_round
from ccb.basis import CausalControlBasis
from ccb.composition import Composition
from ccb.errors import EstimatesError
from ccb.estimates import AdaptiveRecord, WalkoutResult

from .runner import run_walkouts
from .walkout import WalkoutConfig


def run_adaptive(
    config: WalkoutConfig,
    compositions: Iterable[Composition | str],
    seed: int,
    settings: Adaptive,
    *,
    workers: int | None = None,
    client=None,
    scheduler: str | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    basis: CausalControlBasis | None = None,
) -> tuple[list[WalkoutResult], AdaptiveRecord]:
    """The walkouts of an adaptive estimate of `compositions` (``ccb.adaptive``), sorted
    by (composition order, index), and the record of how it stopped. The executors,
    checkpoint and progress are `run_walkouts`'s."""
    if not isinstance(settings, Adaptive):
        raise EstimatesError(f"the adaptive settings must be an Adaptive, not {settings!r}.")
    settings = settings.validate()
    labels = [Composition.parse(c).label for c in compositions]
    if not isinstance(resume, bool):  # before it decides which rounds resume
        raise EstimatesError(f"resume must be True or False, not {resume!r}.")
    held: dict[str, list[WalkoutResult]] = {label: [] for label in labels}
    bar = tqdm(
        disable=not progress, unit="walkout", dynamic_ncols=True,
        desc=f"{config.action} walkout ({config.fidelity}, adaptive)",
    )  # fmt: skip
    rounds = 0
    try:
        while not isinstance(more := next_round(_scores(held), settings), Stop):
            indices = {
                label: range(len(held[label]), len(held[label]) + more.get(label, 0))
                for label in labels
            }
            results = run_walkouts(
                config, labels, settings.max_walkouts, seed, workers=workers, client=client,
                scheduler=scheduler, checkpoint=checkpoint, resume=resume or rounds > 0,
                progress=bar, basis=basis, indices=indices,
            )  # fmt: skip
            for r in results:  # in index order, after the ones held
                held[r.composition_label].append(r)
            rounds += 1
            bar.update(sum(map(len, held.values())) - bar.n)  # the checkpoint's too
            bar.set_postfix_str(f"round {rounds}", refresh=True)
    finally:
        bar.close()
    results = [r for label in labels for r in held[label]]
    record = AdaptiveRecord(
        RULE, settings.epsilon, settings.confidence, settings.first, settings.batch,
        settings.max_walkouts, rounds, more.reason, len(results),
    )  # fmt: skip
    return results, record


def _scores(held: dict[str, list[WalkoutResult]]) -> dict[str, list[float]]:
    return {label: [r.score for r in results] for label, results in held.items()}
