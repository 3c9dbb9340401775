"""The causal control basis (Φ, G_C, G_T) as plain, validated data.

- **Φ** is a tuple of :class:`ControllerSpec`: a named controller of a registered ``kind``
  (the Drake side registers ``pose``, ``pos``, ``rot`` and ``screw``; users add their own) and
  its convergence tolerance in the controller's units: ``pos`` [m], ``rot`` [rad], ``screw``
  [rad]; ``pose`` uses the ``pos`` and ``rot`` units for its two parts.
- **G_C** is a tuple of :class:`CausalGraph`: what a controller or multi-objective *connect*
  action needs first (preconditions), which controllers it runs, and what holds once it has
  converged (effects), as in the paper's Figs. 3 and 4. Predicates are strings with
  parameters, ``"holding(?obj)"``; ``?x`` is a variable, a bare word a constant.
- **G_T** is a tuple of :class:`TemporalGraph`: the sequence of low-level :class:`Step` s of
  one symbolic action (Fig. 5). A ``compose`` step is the paper's blue box: the composition
  of a causal graph's controllers that the estimates select at run time.

Nothing here knows about furniture; the furniture basis is data
(``ccb/data/furniture_basis.yaml``, loaded by :func:`default_basis`).

**Cycles.** Construction rejects two kinds:

1. *Temporal*: the graph whose nodes are actions, with an edge A → B when a step of A is
   ``action: B``, must be acyclic; otherwise expanding A never ends.
2. *Causal*: a predicate no causal graph produces is *external* (the world or the planner
   provides it, e.g. ``holding``). A causal graph is *enactable* when each of its
   preconditions is external or is an effect of some enactable graph (least fixed point;
   predicates match by name, parameters ignored). A graph that is not enactable has a
   precondition that can only be produced through itself, e.g. ``connect`` needing
   ``connected(...)`` that only ``connect`` produces; that dependency cycle is an error.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from ccb.composition import (
    MAX_CONTROLLERS,
    Chain,
    Composition,
    all_compositions,
    permutations_of,
)
from ccb.errors import BasisError
from ccb.io import MAX_YAML_BYTES, load_yaml, read_bounded

STEP_KINDS = ("gripper_open", "gripper_close", "move", "controller", "compose", "connect", "action")
"""Step kinds. ``move`` names a pose target (``pre_grasp``, ``grasp``, ``post_grasp``,
``ready``), ``controller`` a controller, ``action`` another action (a sub-action), ``compose``
optionally a causal graph (default: the one named like the action); the rest name nothing."""

_NEEDS_TARGET = {"move", "controller", "action"}
_NO_TARGET = {"gripper_open", "gripper_close", "connect"}
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*\Z")
_PREDICATE = re.compile(r"\s*([A-Za-z_][\w\-]*)\s*(?:\((.*)\))?\s*\Z")
_ARG = re.compile(r"\??[A-Za-z0-9_][\w\-]*\Z")
_BLUE = "#2f6fdf"


def _name(value: Any, what: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise BasisError(f"{what} must be a name (letters, digits, '_' or '-'), got {value!r}.")
    return value


def _names(values: Any, what: str) -> tuple[str, ...]:
    if isinstance(values, str) or not isinstance(values, Iterable):
        raise BasisError(f"{what} must be a list of names, got {values!r}.")
    return tuple(_name(v, f"each of {what}") for v in values)


def _predicate(text: Any, what: str) -> str:
    """Canonical form ``name(a, ?b)`` of a predicate string, so spacing never changes a hash."""
    m = _PREDICATE.match(text) if isinstance(text, str) else None
    args = [] if m is None or m[2] is None else [a.strip() for a in m[2].split(",")]
    if m is None or not all(_ARG.match(a) for a in args) or m[2] == "":
        raise BasisError(f"{what} must be a predicate like 'holding(?obj)', got {text!r}.")
    return f"{m[1]}({', '.join(args)})" if args else m[1]


def predicate_name(predicate: str) -> str:
    """The name of a predicate string: ``"holding(?obj)"`` → ``"holding"``."""
    return predicate.split("(", 1)[0]


def _predicates(values: Any, what: str) -> tuple[str, ...]:
    if isinstance(values, str) or not isinstance(values, Iterable):
        raise BasisError(f"{what} must be a list of predicates, got {values!r}.")
    return tuple(_predicate(v, f"each of {what}") for v in values)


def _set(obj: object, **values: Any) -> None:
    for key, value in values.items():
        object.__setattr__(obj, key, value)


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of Φ: ``kind`` names a registered implementation, ``tolerance`` is
    its convergence threshold in its own units (pos [m], rot [rad], screw [rad]; pose uses
    both), ``params`` are kind-specific settings (e.g. the screw angle ``theta`` [rad])."""

    name: str
    kind: str
    tolerance: float
    description: str = ""
    params: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise BasisError(f"a controller name must be an identifier, got {self.name!r}.")
        _name(self.kind, f"the kind of controller '{self.name}'")
        tol = self.tolerance
        if isinstance(tol, bool) or not isinstance(tol, int | float) or not 0 < tol < math.inf:
            raise BasisError(
                f"the tolerance of controller '{self.name}' must be a positive number, got {tol!r}."
            )
        if not isinstance(self.description, str):
            raise BasisError(f"the description of controller '{self.name}' must be text.")
        if not isinstance(self.params, Mapping) or not all(isinstance(k, str) for k in self.params):
            raise BasisError(f"the params of controller '{self.name}' must map names to values.")
        try:
            json.dumps(dict(self.params), allow_nan=False)
        except (TypeError, ValueError) as e:
            raise BasisError(
                f"the params of controller '{self.name}' must be plain numbers, text or lists."
            ) from e
        _set(self, tolerance=float(tol), params=dict(self.params))
        _check_controller(self)


def _check_controller(spec: ControllerSpec) -> None:
    """Build a registered kind's controller once, so that a bad parameter (a zero or
    negative tolerance, gain or step, a wrong type, an unknown name) fails when the basis
    loads, naming the controller, and not as a fault in every walkout. A kind registered
    later (a user's) is checked where its controllers are made."""
    from ccb.controllers import CONTROLLER_KINDS, controller_from_spec
    from ccb.errors import ControllerError

    if "tolerance" in spec.params:
        raise BasisError(
            f"the params of controller '{spec.name}' repeat its tolerance; give it once, "
            "outside the params."
        )
    if spec.kind in CONTROLLER_KINDS:
        try:
            controller_from_spec(spec)
        except ControllerError as e:
            raise BasisError(f"controller '{spec.name}' ({spec.kind}): {e}.") from None


@dataclass(frozen=True)
class CausalGraph:
    """A causal graph of G_C: running ``controllers`` (composed, for a ``connect`` action)
    where ``preconditions`` hold makes ``effects`` hold once they converge (Figs. 3–4)."""

    name: str
    preconditions: tuple[str, ...] = ()
    controllers: tuple[str, ...] = ()
    effects: tuple[str, ...] = ()
    connect: bool = False
    escape: str | None = None  # a connect's escape controller, run alone when it stalls

    def __post_init__(self) -> None:
        what = f"causal graph '{_name(self.name, 'a causal graph name')}'"
        if self.escape is not None:
            _name(self.escape, f"the escape of {what}")
            if not self.connect:
                raise BasisError(f"only a connect action has an escape; {what} is not one.")
        _set(
            self,
            preconditions=_predicates(self.preconditions, f"the preconditions of {what}"),
            controllers=_names(self.controllers, f"the controllers of {what}"),
            effects=_predicates(self.effects, f"the effects of {what}"),
        )
        if not isinstance(self.connect, bool):
            raise BasisError(f"'connect' of {what} must be true or false.")


@dataclass(frozen=True)
class Step:
    """One low-level step of a temporal graph; ``target`` is what the step names (a pose
    target, a controller, a sub-action, or for ``compose`` an optional causal graph)."""

    kind: str
    target: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in STEP_KINDS:
            raise BasisError(f"step kind {self.kind!r} is unknown; use one of {STEP_KINDS}.")
        if self.target is not None:
            _name(self.target, f"the target of a '{self.kind}' step")

    @property
    def text(self) -> str:
        """A short human label, e.g. ``move pre_grasp``."""
        return self.kind if self.target is None else f"{self.kind} {self.target}"


@dataclass(frozen=True)
class TemporalGraph:
    """A temporal graph of G_T: symbolic ``action(params...)`` runs ``steps`` in order."""

    action: str
    params: tuple[str, ...] = ()
    steps: tuple[Step, ...] = ()

    def __post_init__(self) -> None:
        what = f"temporal graph '{_name(self.action, 'an action name')}'"
        _set(self, params=_names(self.params, f"the params of {what}"), steps=tuple(self.steps))
        if len(set(self.params)) != len(self.params):
            raise BasisError(f"{what} repeats a parameter in {list(self.params)}.")
        if not all(isinstance(s, Step) for s in self.steps):
            raise BasisError(f"the steps of {what} must be Step values.")

    @property
    def compose_step(self) -> Step | None:
        """The composition slot (the blue box), if this action has one."""
        return next((s for s in self.steps if s.kind == "compose"), None)


@dataclass(frozen=True)
class CausalControlBasis:
    """The causal control basis (Φ, G_C, G_T), validated on construction (see the module
    docstring for what counts as a cycle). Build it in Python or with :meth:`from_yaml`."""

    controllers: tuple[ControllerSpec, ...]
    causal_graphs: tuple[CausalGraph, ...] = ()
    temporal_graphs: tuple[TemporalGraph, ...] = ()
    _index: dict[str, dict[str, Any]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _set(
            self,
            controllers=tuple(self.controllers),
            causal_graphs=tuple(self.causal_graphs),
            temporal_graphs=tuple(self.temporal_graphs),
        )
        index = {
            "controller": _unique(self.controllers, "name", "controller", ControllerSpec),
            "causal graph": _unique(self.causal_graphs, "name", "causal graph", CausalGraph),
            "action": _unique(self.temporal_graphs, "action", "action", TemporalGraph),
        }
        _set(self, _index=index)
        if not self.controllers:
            raise BasisError("the basis has no controllers; Φ needs at least one.")
        for graph in self.causal_graphs:
            self._check_causal(graph)
        for graph in self.temporal_graphs:
            self._check_temporal(graph)
        _check_action_cycles(self.temporal_graphs)
        _check_causal_cycles(self.causal_graphs)

    def _check_causal(self, graph: CausalGraph) -> None:
        kind = "connect action" if graph.connect else "causal graph"
        if not graph.controllers:
            raise BasisError(f"{kind} '{graph.name}' names no controllers; it needs at least one.")
        for name in graph.controllers:
            if name not in self._index["controller"]:
                raise BasisError(f"{kind} '{graph.name}' names unknown controller '{name}'.")
        if len(set(graph.controllers)) != len(graph.controllers):
            raise BasisError(f"{kind} '{graph.name}' repeats a controller.")
        if graph.escape is not None:
            if graph.escape not in self._index["controller"]:
                raise BasisError(
                    f"{kind} '{graph.name}' escapes by unknown controller '{graph.escape}'."
                )
            if graph.escape in graph.controllers:
                raise BasisError(
                    f"{kind} '{graph.name}' escapes by '{graph.escape}', one of its own "
                    "controllers."
                )
        if len(graph.controllers) > MAX_CONTROLLERS:
            raise BasisError(
                f"{kind} '{graph.name}' has {len(graph.controllers)} controllers; "
                f"at most {MAX_CONTROLLERS} compose."
            )

    def _check_temporal(self, graph: TemporalGraph) -> None:
        if not graph.steps:
            raise BasisError(f"temporal graph '{graph.action}' has no steps.")
        where = f"of temporal graph '{graph.action}'"
        for i, step in enumerate(graph.steps, 1):
            at = f"step {i} ('{step.kind}') {where}"
            if step.kind in _NEEDS_TARGET and step.target is None:
                raise BasisError(f"{at} names nothing; a '{step.kind}' step needs a target.")
            if step.kind in _NO_TARGET and step.target is not None:
                raise BasisError(f"{at} takes no target, got '{step.target}'.")
            if step.kind == "controller" and step.target not in self._index["controller"]:
                raise BasisError(f"{at} names unknown controller '{step.target}'.")
            if step.kind == "action" and step.target not in self._index["action"]:
                raise BasisError(f"{at} names unknown action '{step.target}'.")
            if step.kind == "compose":
                name = step.target or graph.action
                if name not in self._index["causal graph"]:
                    raise BasisError(
                        f"{at} names nothing: there is no causal graph '{name}' to compose."
                    )
        if sum(s.kind == "compose" for s in graph.steps) > 1:
            raise BasisError(f"temporal graph '{graph.action}' has more than one compose step.")

    # ---- lookups -------------------------------------------------------------------------

    def controller(self, name: str) -> ControllerSpec:
        """The controller called ``name``."""
        return self._get("controller", name)

    def causal(self, name: str) -> CausalGraph:
        """The causal graph called ``name``."""
        return self._get("causal graph", name)

    def temporal(self, action: str) -> TemporalGraph:
        """The temporal graph of symbolic ``action``."""
        return self._get("action", action)

    def _get(self, kind: str, name: str) -> Any:
        try:
            return self._index[kind][name]
        except (KeyError, TypeError):
            known = ", ".join(self._index[kind]) or "none"
            raise BasisError(f"unknown {kind} {name!r}; the basis has {known}.") from None

    @property
    def controller_names(self) -> tuple[str, ...]:
        """Φ's names, in declaration order."""
        return tuple(self._index["controller"])

    @property
    def kinds(self) -> frozenset[str]:
        """The controller kinds this basis needs implementations of."""
        return frozenset(c.kind for c in self.controllers)

    @property
    def connect_actions(self) -> tuple[str, ...]:
        """Actions whose composition slot fills with a connect causal graph, in order."""
        return tuple(
            g.action
            for g in self.temporal_graphs
            if g.compose_step is not None and self.slot_graph(g.action).connect
        )

    def slot_graph(self, action: str) -> CausalGraph:
        """The causal graph whose controllers fill ``action``'s composition slot."""
        step = self.temporal(action).compose_step
        if step is None:
            raise BasisError(f"action '{action}' has no composition slot (no compose step).")
        return self.causal(step.target or action)

    def action_space(self, action: str | None = None) -> tuple[Composition, ...]:
        """The compositions to choose among. For an action with a composition slot (or a
        causal graph name): the permutations of its controllers, e.g. 2 for insert and 6 for
        screw. With no action: the paper's A, the permutations of every non-empty subset of Φ
        (by subset size, then declaration order; subsets of at most MAX_CONTROLLERS)."""
        if action is None:
            return tuple(all_compositions(self.controller_names))
        if not isinstance(action, str):
            raise BasisError(f"an action is named by a string, not {action!r}.")
        if action in self._index["action"]:
            return tuple(permutations_of(self.slot_graph(action).controllers))
        if action in self._index["causal graph"]:
            return tuple(permutations_of(self.causal(action).controllers))
        known = ", ".join(dict.fromkeys([*self._index["action"], *self._index["causal graph"]]))
        raise BasisError(f"unknown action {action!r}; the basis has {known or 'none'}.")

    def recovery_space(self, action: str) -> tuple[Chain, ...]:
        """The recovery chains of a connect `action` whose causal graph has an escape:
        ``escape → c`` for each composition c of its action space, in its order (the
        escape's move first, then the connect by c). Empty without an escape."""
        escape = self.slot_graph(action).escape if action in self._index["action"] else None
        if escape is None:
            return ()
        move = Composition((escape,))
        return tuple(Chain((move, c)) for c in self.action_space(action))

    def escape_of(self, action: str) -> str | None:
        """The name of `action`'s escape controller (its connect graph's), or None."""
        return self.slot_graph(action).escape

    # ---- drawing -----------------------------------------------------------------------------

    def causal_dot(self, name: str) -> str:
        """Graphviz DOT text of the causal graph ``name``."""
        return to_dot(self.causal(name))

    def temporal_dot(self, action: str, composition: Composition | None = None) -> str:
        """DOT text of ``action``'s temporal graph; the blue compose box shows the selected
        ``composition`` when given, else the set of controllers the slot composes."""
        graph = self.temporal(action)
        if graph.compose_step is None:
            return to_dot(graph)
        cg = self.slot_graph(action)
        chosen = composition.label if composition else "{" + ", ".join(cg.controllers) + "}"
        return to_dot(graph, f"compose {cg.name}\n{chosen}")

    # ---- identity and serialisation --------------------------------------------------------

    def fingerprint(self) -> str:
        """sha256 of the basis's canonical JSON. Descriptions are documentation and do not
        enter it; every name, order, tolerance, param, predicate and step does."""
        data = self.to_dict()
        for spec in data["controllers"].values():
            spec.pop("description", None)
        canonical = {k: list(v.items()) for k, v in data.items()}  # keep declaration order
        text = json.dumps(canonical, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def hash(self) -> str:
        """The :meth:`fingerprint`, cached; estimate files carry it to name their basis."""
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = self.fingerprint()
            _set(self, _hash=cached)
        return cached

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The YAML schema as plain data (see :meth:`from_yaml`)."""
        return {
            "controllers": {
                c.name: {
                    "kind": c.kind,
                    "tolerance": c.tolerance,
                    "description": c.description,
                    "params": dict(c.params),
                }
                for c in self.controllers
            },
            "causal_graphs": {
                g.name: {
                    "connect": g.connect,
                    "preconditions": list(g.preconditions),
                    "controllers": list(g.controllers),
                    "effects": list(g.effects),
                    # only when set, so a basis without one keeps its hash
                    **({} if g.escape is None else {"escape": g.escape}),
                }
                for g in self.causal_graphs
            },
            "temporal_graphs": {
                g.action: {
                    "params": list(g.params),
                    "steps": [s.kind if s.target is None else {s.kind: s.target} for s in g.steps],
                }
                for g in self.temporal_graphs
            },
        }

    def to_yaml(self) -> str:
        """YAML text that :meth:`from_yaml` reads back to an equal basis."""
        return yaml.safe_dump(
            self.to_dict(), sort_keys=False, allow_unicode=True, default_flow_style=None, width=4096
        )

    @classmethod
    def from_yaml(cls, source: str | os.PathLike[str]) -> CausalControlBasis:
        """Read a basis from a YAML file path or YAML text. Schema (names are mapping keys)::

            controllers:            # Φ, in order; required, non-empty
              <name>: {kind: <registered kind, default name>, tolerance: <float > 0>,
                       description: <text>, params: {<key>: <value>}}
            causal_graphs:          # G_C; optional
              <name>: {controllers: [<controller>...], preconditions: [<predicate>...],
                       effects: [<predicate>...], connect: <bool, default false>,
                       escape: <controller run alone when the connect stalls; optional>}
            temporal_graphs:        # G_T; optional
              <action>: {params: [<name>...], steps: [<step>...]}

        A step is a bare kind (``gripper_open``, ``gripper_close``, ``compose``, ``connect``)
        or a one-key mapping ``{<kind>: <target>}`` (``{move: pre_grasp}``,
        ``{controller: screw}``, ``{action: pick-up}``, ``{compose: insert}``). Unknown keys,
        duplicate keys, wrong types and missing keys raise :class:`BasisError` naming where.
        Quote predicates inside flow lists (``["holding(?obj)"]``): there ``?`` is YAML syntax.
        """
        text, origin = _read_source(source)
        data = load_yaml(text, BasisError, origin)
        return _from_data(data, origin)


@functools.cache
def default_basis() -> CausalControlBasis:
    """The furniture-assembly basis shipped as package data (``ccb/data/furniture_basis.yaml``),
    read once (the basis is immutable)."""
    text = resources.files("ccb").joinpath("data/furniture_basis.yaml").read_text("utf-8")
    return CausalControlBasis.from_yaml(text)


# ---- validation helpers ----------------------------------------------------------------


def _unique(items: Sequence[Any], key: str, kind: str, cls: type) -> dict[str, Any]:
    index: dict[str, Any] = {}
    for item in items:
        if not isinstance(item, cls):
            raise BasisError(f"each {kind} must be a {cls.__name__}, got {type(item).__name__}.")
        name = getattr(item, key)
        if name in index:
            raise BasisError(f"duplicate {kind} name '{name}'.")
        index[name] = item
    return index


def _check_action_cycles(graphs: Sequence[TemporalGraph]) -> None:
    calls = {g.action: [s.target for s in g.steps if s.kind == "action"] for g in graphs}
    done: set[str] = set()

    def visit(node: str, path: list[str]) -> None:
        if node in path:
            cycle = " → ".join([*path[path.index(node) :], node])
            raise BasisError(f"temporal graphs form a cycle of sub-actions: {cycle}.")
        if node not in done:
            for callee in calls[node]:
                visit(callee, [*path, node])
            done.add(node)

    for action in calls:
        visit(action, [])


def _check_causal_cycles(graphs: Sequence[CausalGraph]) -> None:
    producers: dict[str, list[CausalGraph]] = {}
    for g in graphs:
        for effect in g.effects:
            producers.setdefault(predicate_name(effect), []).append(g)
    enactable: set[str] = set()
    changed = True
    while changed:  # least fixed point; the basis is small
        changed = False
        for g in graphs:
            if g.name not in enactable and all(
                p not in producers or any(h.name in enactable for h in producers[p])
                for p in map(predicate_name, g.preconditions)
            ):
                enactable.add(g.name)
                changed = True
    stuck = [g for g in graphs if g.name not in enactable]
    if not stuck:
        return
    path, g = [], stuck[0]
    while g.name not in path:  # every stuck graph needs some stuck graph: walk to a cycle
        path.append(g.name)
        need = next(
            p
            for p in map(predicate_name, g.preconditions)
            if p in producers and not any(h.name in enactable for h in producers[p])
        )
        g = producers[need][0]
    cycle = " → ".join([*path[path.index(g.name) :], g.name])
    raise BasisError(
        f"causal graph '{stuck[0].name}' can never be enacted: its preconditions can only be "
        f"produced through a cycle of causal graphs ({cycle})."
    )


# ---- YAML -------------------------------------------------------------------------------


def _read_source(source: str | os.PathLike[str]) -> tuple[str, str]:
    """(text, a name for messages). A path-like or a one-line ``*.yaml``/``*.yml`` string is a
    file; any other string is YAML text."""
    is_path = isinstance(source, os.PathLike) or (
        isinstance(source, str) and "\n" not in source and source.endswith((".yaml", ".yml"))
    )
    if not is_path:
        if not isinstance(source, str):
            raise BasisError(f"a basis source must be a path or YAML text, got {source!r}.")
        return source, "basis YAML"
    path = Path(source)
    try:
        return read_bounded(path, MAX_YAML_BYTES).decode("utf-8"), f"basis file {path}"
    except FileNotFoundError:
        raise BasisError(f"basis file {path} does not exist.") from None
    except (OSError, UnicodeDecodeError) as e:
        why = e.strerror if isinstance(e, OSError) and e.strerror else "it is not UTF-8 text"
        raise BasisError(f"basis file {path} cannot be read: {why}.") from None


def _mapping(obj: Any, where: str, required: Sequence[str] = (), optional: Sequence[str] = ()):
    if not isinstance(obj, dict):
        raise BasisError(f"{where} must be a mapping, got {_kind(obj)}.")
    unknown = [k for k in obj if k not in required and k not in optional]
    if unknown:
        allowed = ", ".join([*required, *optional])
        raise BasisError(f"{where} has unknown key '{unknown[0]}'; allowed: {allowed}.")
    for key in required:
        if key not in obj:
            raise BasisError(f"{where} is missing the key '{key}'.")
    return obj


def _typed(value: Any, types: type | tuple[type, ...], where: str, want: str) -> Any:
    wrong_bool = isinstance(value, bool) and types is not bool
    if wrong_bool or not isinstance(value, types):
        hint = ""
        if isinstance(value, str) and want.endswith("number"):
            hint = " (YAML 1.1 reads '5e-3' as text; write 5.0e-3)"
        raise BasisError(f"{where} must be {want}, got {_kind(value)} {value!r}{hint}.")
    return value


def _kind(value: Any) -> str:
    return {dict: "a mapping", list: "a list", str: "text", type(None): "nothing"}.get(
        type(value), type(value).__name__
    )


def _str_list(value: Any, where: str) -> list[str]:
    _typed(value, list, where, "a list")
    for i, item in enumerate(value):
        _typed(item, str, f"{where}[{i}]", "text")
    return value


def _step(value: Any, where: str) -> Step:
    if isinstance(value, str):
        return Step(value)
    if isinstance(value, dict) and len(value) == 1:
        ((kind, target),) = value.items()
        return Step(_typed(kind, str, where, "a step kind"), _typed(target, str, where, "a name"))
    raise BasisError(f"{where} must be a step kind or a one-key mapping {{kind: target}}.")


def _section(top: dict[str, Any], key: str, origin: str) -> dict[str, Any]:
    return _typed(top.get(key) or {}, dict, f"{origin}: {key}", "a mapping")


def _from_data(data: Any, origin: str) -> CausalControlBasis:
    if data is None:
        raise BasisError(f"{origin} is empty.")
    top = _mapping(data, origin, ("controllers",), ("causal_graphs", "temporal_graphs"))
    controllers, causal, temporal = [], [], []
    for name, spec in _section(top, "controllers", origin).items():
        w = f"{origin}: controllers.{name}"
        _mapping(spec, w, ("tolerance",), ("kind", "description", "params"))
        controllers.append(
            ControllerSpec(
                name=name,
                kind=_typed(spec.get("kind", name), str, f"{w}.kind", "text"),
                tolerance=_typed(spec["tolerance"], (int, float), f"{w}.tolerance", "a number"),
                description=_typed(spec.get("description", ""), str, f"{w}.description", "text"),
                params=_typed(spec.get("params", {}), dict, f"{w}.params", "a mapping"),
            )
        )
    for name, g in _section(top, "causal_graphs", origin).items():
        w = f"{origin}: causal_graphs.{name}"
        _mapping(g, w, ("controllers",), ("preconditions", "effects", "connect", "escape"))
        causal.append(
            CausalGraph(
                name=name,
                preconditions=tuple(_str_list(g.get("preconditions", []), f"{w}.preconditions")),
                controllers=tuple(_str_list(g["controllers"], f"{w}.controllers")),
                effects=tuple(_str_list(g.get("effects", []), f"{w}.effects")),
                connect=_typed(g.get("connect", False), bool, f"{w}.connect", "true or false"),
                escape=_typed(g.get("escape"), (str, type(None)), f"{w}.escape", "a name"),
            )
        )
    for action, g in _section(top, "temporal_graphs", origin).items():
        w = f"{origin}: temporal_graphs.{action}"
        _mapping(g, w, ("steps",), ("params",))
        steps = _typed(g["steps"], list, f"{w}.steps", "a list")
        temporal.append(
            TemporalGraph(
                action=action,
                params=tuple(_str_list(g.get("params", []), f"{w}.params")),
                steps=tuple(_step(s, f"{w}.steps[{i}]") for i, s in enumerate(steps)),
            )
        )
    return CausalControlBasis(tuple(controllers), tuple(causal), tuple(temporal))


# ---- Graphviz DOT -----------------------------------------------------------------------


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(graph: CausalGraph | TemporalGraph, slot: str | None = None) -> str:
    """Graphviz DOT text of a causal graph (preconditions → controllers → effects) or a
    temporal graph (its steps in order, the compose slot as a blue box labelled ``slot``)."""
    lines = []
    if isinstance(graph, CausalGraph):
        lines += [f"digraph {_q('causal ' + graph.name)} {{", "  rankdir=LR;"]
        lines.append(f"  label={_q(graph.name + (' (connect)' if graph.connect else ''))};")
        for i, p in enumerate(graph.preconditions):
            lines.append(f"  p{i} [label={_q(p)}, shape=ellipse];")
        style = f', style=filled, fillcolor="{_BLUE}", fontcolor=white' if graph.connect else ""
        for i, c in enumerate(graph.controllers):
            lines.append(f"  c{i} [label={_q(c)}, shape=box{style}];")
        for i, e in enumerate(graph.effects):
            lines.append(f"  e{i} [label={_q(e)}, shape=ellipse, peripheries=2];")
        for c in range(len(graph.controllers)):
            lines += [f"  p{p} -> c{c};" for p in range(len(graph.preconditions))]
            lines += [f"  c{c} -> e{e};" for e in range(len(graph.effects))]
    elif isinstance(graph, TemporalGraph):
        head = f"{graph.action}({', '.join('?' + p for p in graph.params)})"
        lines += [f"digraph {_q('temporal ' + graph.action)} {{", "  rankdir=LR;"]
        lines.append(f"  label={_q(head)};")
        for i, s in enumerate(graph.steps):
            if s.kind == "compose":
                label = slot or f"compose {s.target or graph.action}"
                attrs = f'shape=box, style=filled, fillcolor="{_BLUE}", fontcolor=white'
            else:
                label, attrs = s.text.replace("_", " "), "shape=box, style=rounded"
            lines.append(f"  s{i} [label={_q(label)}, {attrs}];")
        lines += [f"  s{i} -> s{i + 1};" for i in range(len(graph.steps) - 1)]
    else:
        raise BasisError(f"to_dot draws causal or temporal graphs, not {type(graph).__name__}.")
    return "\n".join([*lines, "}"]) + "\n"
