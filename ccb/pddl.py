"""Symbolic task planning: furniture scenes as PDDL, solved in-process by pyperplan.

A furniture spec is anything with ``name``, ``parts`` (each with ``name`` and ``fixed``) and
``connections`` (each with ``part``, ``target``, ``action`` in {"insert", "screw"},
``part_site`` and ``target_site``). The domain (``ccb/data/assembly_domain.pddl``) models a
one-handed robot; goals come from the connection graph or, as in semantic robot programming,
are inferred from an assembled example scene (:func:`infer_goal`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from pyperplan import grounding
from pyperplan.heuristics import blind, landmarks, lm_cut, relaxation
from pyperplan.pddl.parser import Parser
from pyperplan.search import (
    astar_search,
    breadth_first_search,
    enforced_hillclimbing_search,
    greedy_best_first_search,
    iterative_deepening_search,
    weighted_astar_search,
)

from ccb.checks import is_finite
from ccb.errors import PlanningError
from ccb.io import load_yaml

CONNECT_ACTIONS = ("insert", "screw")

HEURISTICS = {
    "hff": relaxation.hFFHeuristic,
    "hadd": relaxation.hAddHeuristic,
    "hmax": relaxation.hMaxHeuristic,
    "hsa": relaxation.hSAHeuristic,
    "lmcut": lm_cut.LmCutHeuristic,
    "landmark": landmarks.LandmarkHeuristic,
    "blind": blind.BlindHeuristic,
}
SEARCHES = {
    "astar": astar_search,
    "wastar": weighted_astar_search,
    "gbf": greedy_best_first_search,
    "ehs": enforced_hillclimbing_search,
    "bfs": breadth_first_search,
    "ids": iterative_deepening_search,
}
_UNINFORMED = {"bfs", "ids"}  # these take no heuristic

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*\Z")
_PYPERPLAN_DIR = str(Path(grounding.__file__).parent)


@dataclass(frozen=True)
class Action:
    """One grounded symbolic action, e.g. ``(insert column base)``."""

    name: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"({' '.join((self.name, *self.args))})"


@dataclass(frozen=True)
class Plan:
    """A sequence of actions and the wall time it took to find it."""

    actions: tuple[Action, ...]
    planning_s: float  # [s] parse + ground + search, by perf_counter

    def __str__(self) -> str:
        return "\n".join(map(str, self.actions))


def domain_pddl() -> str:
    """The assembly domain shipped with ccb."""
    return (resources.files("ccb") / "data" / "assembly_domain.pddl").read_text(encoding="utf-8")


def problem_pddl(
    spec,
    goal: Iterable[tuple[str, str]] | None = None,
    connected: Iterable[tuple[str, str]] = (),
    holding: str | None = None,
) -> str:
    """The PDDL problem of assembling ``spec`` from a scene.

    The scene: the ``connected`` (part, target) pairs hold, ``holding`` is in the hand, and
    every other non-fixed part lies free on the table. The goal is the (part, target) pairs
    of ``goal``, by default every connection of the furniture.
    """
    names = _part_names(spec)
    fixed = {p.name for p in spec.parts if p.fixed}
    goal = _pairs(
        spec, "goal", [(c.part, c.target) for c in spec.connections] if goal is None else goal
    )
    connected = _pairs(spec, "connected", connected)
    attached = {p for p, _ in connected}
    if holding is not None:
        _check_part(spec, "held", holding)
        if holding in fixed or holding in attached:
            kind = "fixed" if holding in fixed else "already connected"
            raise PlanningError(
                f"The held part {holding!r} is {kind}, so it cannot be in the hand."
            )

    init = [f"(can-{c.action} {c.part} {c.target})" for c in spec.connections]
    init += [f"(connected {p} {t})" for p, t in connected]
    init += [f"(grounded {p})" for p in sorted(_grounded(fixed, connected))]
    init += [f"(on-table {p})" for p in names if p not in fixed | attached and p != holding]
    init.append("(hand-empty)" if holding is None else f"(holding {holding})")
    goals = " ".join(f"(connected {p} {t})" for p, t in goal)
    problem = re.sub(r"[^A-Za-z0-9_-]", "_", f"assemble-{spec.name}")
    return (
        f"(define (problem {problem})\n"
        "  (:domain assembly)\n"
        f"  (:objects {' '.join(names)} - part)\n"
        "  (:init\n    " + "\n    ".join(init) + ")\n"
        f"  (:goal (and {goals})))\n"
    )


def plan(
    spec,
    goal: Iterable[tuple[str, str]] | None = None,
    connected: Iterable[tuple[str, str]] = (),
    holding: str | None = None,
    heuristic: str = "hff",
    search: str = "astar",
) -> Plan:
    """Plan the assembly of ``spec`` from a scene (see :func:`problem_pddl`)."""
    if not all(hasattr(spec, a) for a in ("name", "parts", "connections")):
        raise PlanningError(f"plan takes a furniture spec (load_furniture(name)), not {spec!r}.")
    for role, pairs in (("goal", goal), ("connected", connected)):
        if pairs is not None and not isinstance(pairs, Iterable):
            raise PlanningError(f"{role} must be a list of (part, target) pairs, not {pairs!r}.")
    for what, value, known in (("heuristic", heuristic, HEURISTICS), ("search", search, SEARCHES)):
        if not isinstance(value, str):
            raise PlanningError(f"Unknown {what} {value!r}; choose one of {sorted(known)}.")
    problem = problem_pddl(spec, goal, connected, holding)
    found = plan_pddl(domain_pddl(), problem, heuristic, search)
    by_key = {n.lower(): n for n in _part_names(spec)}  # pyperplan lower-cases names
    actions = tuple(Action(a.name, tuple(by_key[x] for x in a.args)) for a in found.actions)
    return Plan(actions, found.planning_s)


def plan_pddl(domain: str, problem: str, heuristic: str = "hff", search: str = "astar") -> Plan:
    """Solve raw PDDL strings with pyperplan, in-process and quietly."""
    if heuristic not in HEURISTICS:
        raise PlanningError(f"Unknown heuristic {heuristic!r}; choose one of {sorted(HEURISTICS)}.")
    if search not in SEARCHES:
        raise PlanningError(f"Unknown search {search!r}; choose one of {sorted(SEARCHES)}.")
    with _quiet():
        start = time.perf_counter()
        try:
            parser = Parser(None)
            parser.domInput, parser.probInput = domain, problem
            task = grounding.ground(parser.parse_problem(parser.parse_domain(False), False))
            # Grounding iterates over sets, so the operator order (and which of several equal
            # plans the search returns) would follow Python's string hashing; sort it.
            task.operators.sort(key=lambda op: op.name)
        except (Exception, SystemExit) as exc:  # pyperplan raises many kinds, or exits
            # Some errors carry (message, parser state): the state's repr runs to kilobytes.
            text = exc.args[0] if len(exc.args) > 1 and isinstance(exc.args[0], str) else exc
            detail = re.sub(r"^error:?\s*", "", str(text).strip(" '\"!."), flags=re.IGNORECASE)
            detail = detail.splitlines()[0][:200] if detail else detail
            if isinstance(exc, StopIteration):
                detail = "the input ended early"
            raise PlanningError(
                f"pyperplan rejected the PDDL: {detail or type(exc).__name__}."
            ) from exc
        run = SEARCHES[search]
        solution = run(task) if search in _UNINFORMED else run(task, HEURISTICS[heuristic](task))
        elapsed = time.perf_counter() - start
    if solution is None:
        goal = " ".join(sorted(task.goals))
        raise PlanningError(
            f"the goal cannot be reached: {search} search finds no plan for {goal}."
        )
    actions = []
    for op in solution:
        name, *args = op.name.strip("()").split()
        actions.append(Action(name, tuple(args)))
    return Plan(tuple(actions), elapsed)


def generated_table(n_legs: int):
    """A table of ``n_legs`` legs (leg0, leg1, ...) screwed into a fixed top, for benchmarks."""
    if isinstance(n_legs, bool) or not isinstance(n_legs, int) or n_legs < 1:
        raise PlanningError(
            f"A generated table needs a positive whole number of legs, not {n_legs!r}."
        )
    legs = [f"leg{i}" for i in range(n_legs)]
    return _Furniture(
        name=f"table_{n_legs}",
        parts=(_Part("top", True), *(_Part(leg, False) for leg in legs)),
        connections=tuple(
            _Connection(leg, "top", "screw", f"{leg}-top,conn_site", f"top-{leg},conn_site")
            for leg in legs
        ),
    )


def infer_goal(
    spec,
    site_poses: Mapping[tuple[str, str], np.ndarray],
    position_tol: float = 0.005,  # [m]
    angle_tol: float = 0.05,  # [rad]
) -> tuple[tuple[str, str], ...]:
    """The connections that hold in an assembled example scene.

    ``site_poses`` maps (part, site frame name) to the site's 4x4 world pose X_WS. A
    connection holds when its two site frames coincide: origins within ``position_tol`` and
    z axes within ``angle_tol`` of each other. Rotation about z is not checked.
    """
    goal = []
    for c in spec.connections:
        X_a, X_b = (
            _site_pose(site_poses, part, site)
            for part, site in ((c.part, c.part_site), (c.target, c.target_site))
        )
        distance = np.linalg.norm(X_a[:3, 3] - X_b[:3, 3])
        angle = math.acos(float(np.clip(X_a[:3, 2] @ X_b[:3, 2], -1.0, 1.0)))
        if distance <= position_tol and angle <= angle_tol:
            goal.append((c.part, c.target))
    return tuple(goal)


def load_goal_scene(path: str | Path) -> dict[str, np.ndarray]:
    """Part world poses X_WP (4x4) from a goal-scene YAML file.

    Format: ``{furniture: NAME, parts: {PART: {xyz: [x, y, z], rpy: [r, p, y]}, ...}}``,
    xyz in [m], rpy in [rad] (Drake's convention, R = Rz(y) Ry(p) Rx(r)).
    """
    return read_goal_scene(path)[1]


def read_goal_scene(path: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """The furniture name and the part poses of a goal-scene file (see `load_goal_scene`),
    read once by `ccb.io.load_yaml`: no aliases, duplicate keys, deep nesting or files over
    1 MiB. Raises PlanningError, one sentence, for an unreadable or malformed scene."""
    where = f"The goal scene {str(path)!r}"
    try:
        data = load_yaml(Path(path), _GoalSceneYamlError, f"the goal scene {str(path)!r}")
    except _GoalSceneYamlError as exc:  # a sentence: capitalised as ours are
        message = str(exc)
        raise PlanningError(message[:1].upper() + message[1:]) from None
    if not isinstance(data, dict) or not isinstance(data.get("furniture"), str):
        raise PlanningError(f"{where} needs a 'furniture' name at the top level.")
    parts = data.get("parts")
    if not isinstance(parts, dict) or not parts:
        raise PlanningError(f"{where} needs a non-empty 'parts' mapping.")
    poses = {}
    for name, pose in parts.items():
        if not isinstance(pose, dict):
            raise PlanningError(f"{where} gives part {name!r} no 'xyz' and 'rpy'.")
        xyz, rpy = (
            _triple(pose.get(key), f"{where}: {key} of part {name!r}") for key in ("xyz", "rpy")
        )
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = _rpy_matrix(rpy), xyz
        poses[str(name)] = X
    return data["furniture"], poses


class _GoalSceneYamlError(PlanningError):
    """`load_yaml`'s refusal of a goal scene, before it is capitalised."""


@dataclass(frozen=True)
class _Part:
    name: str
    fixed: bool


@dataclass(frozen=True)
class _Connection:
    part: str
    target: str
    action: str
    part_site: str
    target_site: str


@dataclass(frozen=True)
class _Furniture:
    name: str
    parts: tuple[_Part, ...]
    connections: tuple[_Connection, ...]


class _FromPyperplan(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.pathname.startswith(_PYPERPLAN_DIR)


@contextlib.contextmanager
def _quiet():
    """Silence pyperplan's root-logger INFO messages and prints, and nothing else."""
    root = logging.getLogger()
    guard, mute = logging.NullHandler(), _FromPyperplan()  # guard: no implicit basicConfig()
    root.addHandler(guard)
    root.addFilter(mute)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        root.removeFilter(mute)
        root.removeHandler(guard)


def _part_names(spec) -> list[str]:
    names = [p.name for p in spec.parts]
    for name in names:
        if not isinstance(name, str) or not _NAME.match(name):
            raise PlanningError(f"Part name {name!r} of {spec.name} is not a valid PDDL name.")
    if len({n.lower() for n in names}) != len(names):
        raise PlanningError(f"The part names of {spec.name} repeat (PDDL ignores case).")
    for c in spec.connections:
        for end in (c.part, c.target):
            _check_part(spec, "connected", end, names)
        if c.action not in CONNECT_ACTIONS:
            raise PlanningError(
                f"Connection {c.part}->{c.target} of {spec.name} has action {c.action!r}, "
                f"not one of {CONNECT_ACTIONS}."
            )
    return names


def _check_part(spec, role: str, name, names=None) -> None:
    if name not in (names if names is not None else [p.name for p in spec.parts]):
        raise PlanningError(f"The {role} part {name!r} is not a part of {spec.name}.")


def _pairs(spec, role: str, pairs) -> list[tuple[str, str]]:
    out = []
    for pair in pairs:
        if not (isinstance(pair, tuple | list) and len(pair) == 2):
            raise PlanningError(f"Each {role} entry must be a (part, target) pair, not {pair!r}.")
        for name in pair:
            _check_part(spec, role, name)
        if tuple(pair) not in out:
            out.append(tuple(pair))
    return out


def _grounded(fixed: set[str], connected: list[tuple[str, str]]) -> set[str]:
    """The fixed parts and, transitively, the parts connected onto them."""
    grounded, grew = set(fixed), True
    while grew:
        new = {p for p, t in connected if t in grounded} - grounded
        grounded |= new
        grew = bool(new)
    return grounded


def _site_pose(site_poses, part: str, site: str) -> np.ndarray:
    if (part, site) not in site_poses:
        raise PlanningError(f"The example scene has no pose for site {site!r} of part {part!r}.")
    X = np.asarray(site_poses[part, site], dtype=float)
    if X.shape != (4, 4):
        raise PlanningError(f"The pose of site {site!r} of part {part!r} is not a 4x4 matrix.")
    return X


def _triple(value, what: str) -> np.ndarray:
    ok = isinstance(value, list) and len(value) == 3
    if not ok or not all(is_finite(v) for v in value):
        raise PlanningError(f"{what} must be a list of three numbers, not {value!r}.")
    return np.array(value, dtype=float)


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """R = Rz(y) Ry(p) Rx(r), as Drake's RollPitchYaw."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx
