"""Symbolic task planning: furniture scenes as PDDL, solved in-process by pyperplan.

A furniture spec is anything with ``name``, ``parts`` (each with ``name`` and ``fixed``) and
``connections`` (each with ``part``, ``target``, ``action``, ``part_site`` and
``target_site``; ``action`` is a connect action of the basis, e.g. insert or screw). The
domain of a one-handed robot is generated from the causal control basis
(:func:`domain_pddl`): its temporal graphs are the actions, so a connect action added to a
basis is plannable with no other file. Goals come from the connection graph or, as in
semantic robot programming, are inferred from an assembled example scene (:func:`infer_goal`).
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

from ccb.basis import CausalControlBasis, TemporalGraph, default_basis, predicate_name
from ccb.checks import is_finite
from ccb.errors import PlanningError
from ccb.io import load_yaml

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


def domain_pddl(basis: CausalControlBasis | None = None) -> str:
    """The STRIPS domain (``:strips :typing``, what pyperplan reads) generated from
    ``basis``, by default the shipped one (:func:`ccb.basis.default_basis`).

    Each temporal graph is an action, its parameters ranging over the parts (type
    ``part``). Its steps run in order over a symbolic state: the action's precondition is
    what a step needs that no earlier step of the action established (``at-pose(?obj,
    ready)`` after ``move ready`` is internal), its effect the state's net change. The
    acted-on object ``?obj`` is the first parameter and the target the second, as the
    supervisor reads an action's arguments; a causal graph's variables bind to the
    parameters by name. What each step kind means:

    - ``gripper_close`` grasps ``?obj``: needs ``hand-empty`` and ``on-table(?obj)``; gives
      ``holding(?obj)``, not ``hand-empty``, not ``on-table(?obj)``.
    - ``gripper_open`` releases ``?obj`` when the state holds it: gives ``hand-empty``, not
      ``holding(?obj)``, and ``on-table(?obj)`` unless a connect step joined it. On a hand
      not known to hold ``?obj`` it gives only not ``holding(?obj)``: it would drop anything
      else held, so a later grasp needs ``hand-empty`` from the start (pick-up).
    - ``move X`` gives ``at-pose(?obj, X)`` and ends ``?obj``'s other poses.
    - ``compose`` needs its causal graph's preconditions and gives its effects.
    - ``connect`` joins the held ``?obj`` onto a grounded ``?target`` where the furniture
      has that connection: needs ``holding(?obj)``, ``grounded(?target)`` and
      ``can-<action>(?obj, ?target)`` (the action owning the step; :func:`problem_pddl`
      writes these facts from the connections); gives ``connected(?obj, ?target)`` and
      ``grounded(?obj)``. The actions with a connect step are :func:`connect_actions`.
    - ``controller`` moves to a goal bound at run time: no symbolic change.
    - ``action Y`` runs Y's steps in place; Y's parameters must be the caller's, by name.

    Arguments that are not parameters: a constant (``ready``) or a variable that is no
    parameter (``?theta``, ``?goal``) names a pose or an angle, which no PDDL object
    stands for. A fact with one is kept inside the action: as an effect it is left out of
    the domain (``screwed(?obj, ?theta)``); as a precondition an earlier step of the action
    must establish it. Effects on parts that nothing needs (``aligned``) stay: pyperplan's
    relevance analysis prunes them, so they cost nothing.

    The scene's predicates (``hand-empty``, ``holding``, ``on-table``, ``grounded``,
    ``connected``) and each connect action's ``can-<action>`` are always declared. Raises
    PlanningError, one sentence, for a basis PDDL cannot state: a precondition on a pose or
    angle that no earlier step establishes, one an earlier step undoes, a name that is no
    PDDL name (or twins another in all but case), a predicate with two arities, a step
    lacking the parameter it acts on.
    """
    basis = _basis(basis)
    schemas = _schemas(basis)
    lines = [
        f"; Generated by ccb.pddl.domain_pddl from the causal control basis {basis.hash[:12]}:",
        "; one action per temporal graph (see domain_pddl's docstring for what steps mean).",
        "(define (domain assembly)",
        "  (:requirements :strips :typing)",
        "  (:types part)",
        "  (:predicates",
        *(f"    {_declaration(name, args)}" for name, args in _arities(schemas).items()),
    ]
    lines[-1] += ")"
    for s in schemas:
        effect = [*map(_atom, s.adds), *(f"(not {_atom(f)})" for f in s.dels)]
        lines += [
            "",
            f"  ; {s.name}: {s.steps}",
            f"  (:action {s.name}",
            f"    :parameters ({' '.join(f'?{p} - part' for p in s.params)})",
            f"    :precondition {_and(map(_atom, s.needs))}",
            f"    :effect {_and(effect)})",
        ]
    return "\n".join(lines) + ")\n"


def connect_actions(basis: CausalControlBasis | None = None) -> tuple[str, ...]:
    """The actions of ``basis`` (default: the shipped one) that make a furniture connection:
    those with a connect step of their own, in declaration order. A connection's ``action``
    must be one of them. Refuses a basis :func:`domain_pddl` refuses, with its sentence."""
    schemas = _schemas(_basis(basis))
    _arities(schemas)  # the whole domain checked, whichever is asked first
    return tuple(s.name for s in schemas if s.connects)


def problem_pddl(
    spec,
    goal: Iterable[tuple[str, str]] | None = None,
    connected: Iterable[tuple[str, str]] = (),
    holding: str | None = None,
    basis: CausalControlBasis | None = None,
) -> str:
    """The PDDL problem of assembling ``spec`` from a scene, for the domain of ``basis``
    (:func:`domain_pddl`; default: the shipped basis).

    The scene: the ``connected`` (part, target) pairs hold, ``holding`` is in the hand, and
    every other non-fixed part lies free on the table. The goal is the (part, target) pairs
    of ``goal``, by default every connection of the furniture. Each connection's action
    must be one of the basis's :func:`connect_actions`.
    """
    names = _part_names(spec)
    actions = connect_actions(basis)
    for c in spec.connections:
        if c.action not in actions:
            raise PlanningError(
                f"Connection {c.part}->{c.target} of {spec.name} has action {c.action!r}, "
                f"not a connect action of the basis ({', '.join(actions) or 'it has none'})."
            )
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
    basis: CausalControlBasis | None = None,
) -> Plan:
    """Plan the assembly of ``spec`` from a scene (see :func:`problem_pddl`) in the domain
    generated from ``basis`` (:func:`domain_pddl`; default: the shipped basis)."""
    if not all(hasattr(spec, a) for a in ("name", "parts", "connections")):
        raise PlanningError(f"plan takes a furniture spec (load_furniture(name)), not {spec!r}.")
    for role, pairs in (("goal", goal), ("connected", connected)):
        if pairs is not None and not isinstance(pairs, Iterable):
            raise PlanningError(f"{role} must be a list of (part, target) pairs, not {pairs!r}.")
    for what, value, known in (("heuristic", heuristic, HEURISTICS), ("search", search, SEARCHES)):
        if not isinstance(value, str):
            raise PlanningError(f"Unknown {what} {value!r}; choose one of {sorted(known)}.")
    domain = domain_pddl(basis)
    found = plan_pddl(
        domain, problem_pddl(spec, goal, connected, holding, basis), heuristic, search
    )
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


# ---- the domain, generated from the basis ---------------------------------------------

_Fact = tuple[str, tuple[str, ...]]  # (predicate, arguments): ("holding", ("?obj",))
# The scene's predicates, as problem_pddl writes them: every domain declares them.
_WORLD = {
    "hand-empty": (),
    "holding": ("?obj",),
    "on-table": ("?obj",),  # free: loose on the table, not held, not connected
    "grounded": ("?obj",),  # fixed, or connected to something grounded
    "connected": ("?obj", "?target"),
}
# Words of PDDL's own syntax, which no predicate or action may be called.
_KEYWORDS = frozenset(
    "and or not imply either exists forall when define domain problem object".split()
)


@dataclass(frozen=True)
class _Schema:
    """One generated action: its parameters, what it needs, adds and deletes."""

    name: str
    params: tuple[str, ...]
    needs: tuple[_Fact, ...]
    adds: tuple[_Fact, ...]
    dels: tuple[_Fact, ...]
    connects: bool  # a connect step of its own: it joins a connection `can-<name>` allows
    steps: str  # the temporal graph, for a comment


def _basis(basis) -> CausalControlBasis:
    if basis is None:
        return default_basis()
    if not isinstance(basis, CausalControlBasis):
        raise PlanningError(f"A domain is generated from a CausalControlBasis, not {basis!r}.")
    return basis


def _schemas(basis: CausalControlBasis) -> tuple[_Schema, ...]:
    schemas = tuple(_schema(basis, g) for g in basis.temporal_graphs)
    if not schemas:
        raise PlanningError("The basis has no temporal graphs, so it has no actions to plan.")
    _no_case_twins([s.name for s in schemas], "action names")
    return schemas


def _schema(basis: CausalControlBasis, graph: TemporalGraph) -> _Schema:
    """Run ``graph``'s steps over a symbolic state (see :func:`domain_pddl`)."""
    where = f"action '{graph.action}'"
    _pddl_name(graph.action, f"The name of {where}")
    for p in graph.params:
        _pddl_name(p, f"Parameter '{p}' of {where}", keyword=False)  # written ?p
    _no_case_twins(graph.params, f"parameters of {where}")
    state: dict[_Fact, bool] = {}  # what the steps so far made true, or false
    needs: list[_Fact] = []
    changed: list[_Fact] = []  # in the order of first change
    joined: set[str] = set()  # objects a connect step joined: released, they stay put
    connects = False

    def need(fact: _Fact, at: str) -> None:
        if fact in state:  # an earlier step established (or undid) it: internal
            if not state[fact]:
                raise PlanningError(
                    f"{at} needs {_text(fact)}, which an earlier step undoes, so the action "
                    "can never run."
                )
            return
        stray = _stray(fact, graph.params)
        if stray is not None:
            raise PlanningError(
                f"{at} needs {_text(fact)}, which no earlier step establishes and which "
                f"PDDL cannot state: '{stray}' is not a parameter of {where}."
            )
        needs.append(fact)
        state[fact] = True

    def give(fact: _Fact, value: bool = True) -> None:
        state[fact] = value
        if fact not in changed:
            changed.append(fact)

    for step, owner, at in _expand(basis, graph, where):
        roles = [f"?{p}" for p in owner.params[:2]]
        wants = {"connect": 2, "gripper_open": 1, "gripper_close": 1, "move": 1}
        if len(roles) < wants.get(step.kind, 0):
            which = "a second parameter (the target)" if roles else "a parameter (the object)"
            raise PlanningError(f"{at} acts on {which}, which {where} lacks.")
        obj, target = (roles + [None, None])[:2]
        if step.kind == "gripper_close":
            need(("hand-empty", ()), at)
            need(("on-table", (obj,)), at)
            give(("holding", (obj,)))
            give(("hand-empty", ()), False)
            give(("on-table", (obj,)), False)
        elif step.kind == "gripper_open":
            if state.get(("holding", (obj,))):
                give(("hand-empty", ()))
                if obj not in joined:
                    give(("on-table", (obj,)))
            give(("holding", (obj,)), False)
        elif step.kind == "move":
            for fact in [f for f in state if f[0] == "at-pose" and f[1][:1] == (obj,)]:
                give(fact, False)
            give(("at-pose", (obj, step.target)))
        elif step.kind == "compose":
            causal = basis.causal(step.target or owner.action)
            for text in causal.preconditions:
                need(_fact(text), f"{at} (causal graph '{causal.name}')")
            for text in causal.effects:
                give(_fact(text))
        elif step.kind == "connect":
            need(("holding", (obj,)), at)
            need(("grounded", (target,)), at)
            need((f"can-{owner.action}", (obj, target)), at)
            give(("connected", (obj, target)))
            give(("grounded", (obj,)))
            joined.add(obj)
            connects = connects or owner is graph
    # The net change, on parts only: facts on poses and angles stay inside the action.
    net = [f for f in changed if _stray(f, graph.params) is None]
    return _Schema(
        name=graph.action,
        params=graph.params,
        needs=tuple(needs),
        adds=tuple(f for f in net if state[f] and f not in needs),
        dels=tuple(f for f in net if not state[f]),
        connects=connects,
        steps=", ".join(s.text for s in graph.steps),
    )


def _expand(basis: CausalControlBasis, graph: TemporalGraph, where: str):
    """(step, the temporal graph it belongs to, where it is) for ``graph``'s steps, with
    sub-actions run in place (the basis has no cycles of them)."""
    for i, step in enumerate(graph.steps, 1):
        at = f"Step {i} ({step.text}) of {where}"
        if step.kind != "action":
            yield step, graph, at
            continue
        sub = basis.temporal(step.target)
        missing = [p for p in sub.params if p not in graph.params]
        if missing:
            raise PlanningError(
                f"{at} runs '{sub.action}', whose parameter '{missing[0]}' is not one of "
                f"{where}'s {list(graph.params)}."
            )
        yield from _expand(basis, sub, f"action '{sub.action}' in {at[0].lower()}{at[1:]}")


def _arities(schemas: tuple[_Schema, ...]) -> dict[str, tuple[str, ...]]:
    """Every predicate the domain declares, with the arguments of its first use: the
    scene's, each connecting action's ``can-<action>``, then the basis's."""
    declared = dict(_WORLD)
    declared |= {f"can-{s.name}": ("?obj", "?target") for s in schemas if s.connects}
    for s in schemas:
        for name, args in (*s.needs, *s.adds, *s.dels):
            _pddl_name(name, f"Predicate '{name}' of action '{s.name}'")
            known = declared.setdefault(name, args)
            if len(known) != len(args):
                raise PlanningError(
                    f"Predicate '{name}' has {len(args)} arguments in action '{s.name}' and "
                    f"{len(known)} elsewhere; a PDDL predicate has one arity."
                )
    _no_case_twins(declared, "predicates")
    return declared


def _fact(predicate: str) -> _Fact:
    """A basis predicate (canonical, ``at-pose(?obj, ready)``) as a fact."""
    name = predicate_name(predicate)
    inner = predicate[len(name) + 1 : -1]
    return name, tuple(inner.split(", ")) if inner else ()


def _stray(fact: _Fact, params: tuple[str, ...]) -> str | None:
    """The first argument of ``fact`` that is no parameter (a constant, another variable)."""
    return next((a for a in fact[1] if a[:1] != "?" or a[1:] not in params), None)


def _text(fact: _Fact) -> str:
    return f"{fact[0]}({', '.join(fact[1])})" if fact[1] else fact[0]


def _and(atoms) -> str:
    return f"(and {' '.join(atoms)})".replace("(and )", "(and)")


def _atom(fact: _Fact) -> str:
    return f"({' '.join((fact[0], *fact[1]))})"


def _declaration(name: str, args: tuple[str, ...]) -> str:
    if len(set(args)) != len(args):  # p(?obj, ?obj) at first use: declare distinct names
        args = tuple(f"?x{i}" for i in range(1, len(args) + 1))
    return f"({' '.join((name, *(f'{a} - part' for a in args)))})"


def _pddl_name(name: str, what: str, keyword: bool = True) -> None:
    if not _NAME.match(name) or (keyword and name.lower() in _KEYWORDS):
        raise PlanningError(
            f"{what} cannot be written in PDDL, which needs a name of ASCII letters, digits, "
            "'-' and '_' that starts with a letter and is no keyword."
        )


def _no_case_twins(names, what: str) -> None:
    seen: dict[str, str] = {}
    for name in names:
        twin = seen.setdefault(name.lower(), name)
        if twin != name:
            raise PlanningError(
                f"The {what} include '{twin}' and '{name}', which differ only in case "
                "(PDDL ignores case)."
            )


# ---- helpers --------------------------------------------------------------------------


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
