"""Selection at execution by the state-conditioned P̂ (``ccb assemble --method conditioned``).

The estimates' P̂(s'|s, a) is averaged over states; `ccb.conditioned.ConditionedEstimator`
conditions it on the state (q, q'). Here it ranks a connect action's entries, its
compositions and its recovery chains (`escape → c`), at the state the arm is in when each
connect attempt starts, and the supervisor runs the best that has not already failed in that
action (`ccb.systems.steps.Compose`): the conditioned choice first, and after a failed
connect a re-selection at the new state, at most `max_connect_attempts` times in all.

`fit_conditioned` fits one estimator per connect action, once per run of trials, from
training records (`ccb estimate --records`, and `--recovery` for the chains), checked as
`ccb evaluate` checks them (`ccb.diagrams.evaluate.load_training`): the action, the robot's
arm, the basis and dynamic walkouts, since execution is dynamic (kinematic walkouts know no
tracking or contact). `ConditionedSelector` is the supervisor's selector for one trial.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from ccb.composition import Chain, Composition, parse_entry
from ccb.conditioned import ConditionedEstimator, Records
from ccb.errors import CcbError, ExecutionError
from ccb.estimates import ROBOT

FIDELITY = "dynamic"  # the walkouts execution's training records must come from


def default_training_path(action: str, robot: str = ROBOT) -> Path:
    """The shipped training records of `action` on `robot` ("<robot>/<arm>") from ready
    starts (package data; it may not exist): ``records_<action>_ready.npz`` for Baxter's
    right arm, ``records_<action>_ready_<robot>_<arm>.npz`` for another."""
    suffix = "_ready" + ("" if robot == ROBOT else "_" + robot.replace("/", "_"))
    return Path(str(files("ccb") / "data" / f"records_{action}{suffix}.npz"))


@dataclass(frozen=True)
class Trained:
    """One connect action's conditioned estimator, fitted on its training records: the
    entries it ranks (`labels`: the compositions, then the recovery chains), the files and
    their sha256 (the order of `files`), and the rows it learnt from."""

    estimator: ConditionedEstimator
    labels: tuple[str, ...]
    files: tuple[str, ...]
    sha256: str
    rows: int


def entry_labels(basis, action: str) -> tuple[str, ...]:
    """The labels of `action`'s entries: its compositions, then its recovery chains."""
    return tuple(e.label for e in (*basis.action_space(action), *basis.recovery_space(action)))


def fit_conditioned(basis, actions, paths=(), robot: str = ROBOT) -> dict[str, Trained]:
    """{action: Trained} for each of the connect `actions`: fitted on the files of `paths`
    whose records are of that action (each file must be of one of them), else on the
    shipped `default_training_path`. Every entry needs walkouts in them. A one-sentence
    CcbError for a missing, foreign or mismatched file (`load_training`'s checks, dynamic
    walkouts only)."""
    from .evaluate import load_training

    actions = list(actions)
    given: dict[str, list[Path]] = {a: [] for a in actions}
    for path in map(Path, paths):
        action = Records.load(path).meta.get("action")
        if action not in given:
            uses = ", ".join(actions) or "no connect action"
            raise ExecutionError(
                f"training records {path} are of {action!r}, an action this plan does not "
                f"connect by (it uses {uses})."
            )
        given[action].append(path)
    trained = {}
    for action in actions:
        files_ = given[action] or [default_training_path(action, robot)]
        if not given[action] and not files_[0].is_file():
            raise ExecutionError(
                f"conditioned selection of {action} needs training records: no shipped "
                f"{files_[0].name} exists, so pass --train FILE (`ccb estimate {action} --starts "
                "ready --records FILE`, and again with --recovery for the chains)."
            )
        labels = entry_labels(basis, action)
        records, sha = load_training(files_, action, robot, basis, FIDELITY, labels)
        estimator = ConditionedEstimator().fit(records.subset(labels))
        trained[action] = Trained(estimator, labels, tuple(map(str, files_)), sha, len(records))
    return trained


class ConditionedSelector:
    """The supervisor's selector (`Supervisor(selector=...)`) by the conditioned P̂: called
    at every connect attempt (`every_attempt`) with the arm's angles q [rad] where the
    attempt starts and the target site's pose X_WS, it ranks every entry of the action by
    P̂(q, q'), best first. q' is the arm at the goal as the walkouts' `start_at` computes it
    for online walkouts: the held site on the target site at its nearest allowed rotation,
    by IK seeded at q, and a goal set from the start (screw's wrist) from q. Where no IK
    reaches the goal, the entries rank by their averaged P̂ (p̄).

    Its workers (one per held part) only compute q'; they run no walkout."""

    every_attempt = True  # the supervisor re-selects at each attempt, without what failed

    def __init__(self, scenario, furniture, basis, plan, trained: dict[str, Trained]):
        """`trained`: `fit_conditioned`'s, for every connect action of `plan`."""
        from .walkout import WalkoutConfig, WalkoutWorker

        self._trained, self._workers = trained, {}
        self._entries: dict[str, Composition | Chain] = {}
        for a in plan.actions:
            if a.name not in basis.connect_actions:
                continue
            if not isinstance(trained.get(a.name), Trained):
                raise ExecutionError(
                    f"conditioned selection of {a.name} needs its estimator from "
                    f"fit_conditioned, not a {type(trained.get(a.name)).__name__}"
                )
            if (a.name, a.args[0]) not in self._workers:
                config = WalkoutConfig.from_scenario(
                    scenario, furniture, a.name, part=a.args[0], fidelity="kinematic"
                )
                self._workers[(a.name, a.args[0])] = WalkoutWorker(config, basis)
            self._entries.update({x: parse_entry(x) for x in trained[a.name].labels})

    def __call__(self, action, q, X_WS) -> tuple[list, float]:
        """([(entry, P̂), ...] best first, seconds). Ties go to the higher p̄, then to the entry
        of fewer stages (a composition before a chain, which moves the arm first), then by
        label."""
        started = time.perf_counter()
        trained = self._trained[action.name]
        est = trained.estimator
        try:
            q_start, q_goal, _ = self._workers[(action.name, action.args[0])].start_at(q, X_WS)
            p = est.predict_all(q_start, q_goal, trained.labels)
        except CcbError:  # no goal configuration from here: the averaged P̂
            p = {label: est.p_bar[label] for label in trained.labels}
        entries = self._entries
        order = sorted(trained.labels, key=lambda x: (-p[x], -est.p_bar[x], _stages(entries[x]), x))
        ranked = [(entries[x], p[x]) for x in order]
        return ranked, time.perf_counter() - started


def _stages(entry) -> int:
    return len(entry.stages) if isinstance(entry, Chain) else 1
