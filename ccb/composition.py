"""Ordered compositions of controllers, in the paper's notation.

``φ_j ◁ φ_i`` reads "j subject to i": i has the highest priority and j acts in its
nullspace. A :class:`Composition` stores the priority list, highest first
(``("rot", "pos")``), and prints the paper's label, lowest first (``"pos ◁ rot"``).
The two orders are kept apart everywhere: ``priority`` and iteration are highest first,
``label`` and ``str()`` are the paper's notation.

A :class:`Chain` runs compositions one after another, ``"escape → rot ◁ pos"``: each stage
runs until it ends, and the chain goes on to the next while the connect is not made (a
recovery chain: the action's escape move, then a connect). A chain is an entry of an
action's space like a composition, estimated by the same walkouts (`parse_entry`).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

from ccb.errors import ControllerError

MAX_CONTROLLERS = 4
"""The most controllers one composition may hold (the paper's basis composes at most 3)."""

SEPARATOR = " ◁ "
_SPLIT = re.compile(r"◁|<\|")
CHAIN_SEPARATOR = " → "
_CHAIN_SPLIT = re.compile(r"→|->")
MAX_STAGES = 8  # the most stages one chain may hold


@dataclass(frozen=True, slots=True)
class Composition:
    """An ordered composition of distinct controllers, ``priority`` highest first."""

    priority: tuple[str, ...]

    def __post_init__(self) -> None:
        if isinstance(self.priority, str):
            raise ControllerError(
                f"Composition takes a tuple of names; use Composition.parse({self.priority!r})."
            )
        if not isinstance(self.priority, tuple):
            object.__setattr__(self, "priority", _ordered(self.priority, "Composition"))
        _check_strings(self.priority)
        _check_names(self.priority, what=f"composition '{SEPARATOR.join(reversed(self.priority))}'")

    @classmethod
    def parse(cls, text: str | Sequence[str] | Composition) -> Composition:
        """Read a label (``"pos ◁ rot"`` or ``"pos <| rot"``) or a list (``["rot", "pos"]``)."""
        if isinstance(text, Composition):
            return text
        if isinstance(text, str):
            if not text.strip():
                raise ControllerError("A composition label must not be empty.")
            names = [part.strip() for part in _SPLIT.split(text)]
            return cls(tuple(reversed(names)))
        if isinstance(text, Sequence):
            return cls(tuple(text))
        raise ControllerError(
            f"A composition is a label or a list of names, not {type(text).__name__}."
        )

    @property
    def label(self) -> str:
        """The paper's notation, lowest priority first: ``"screw ◁ pos ◁ rot"``."""
        return SEPARATOR.join(reversed(self.priority))

    @property
    def controllers(self) -> frozenset[str]:
        """The controllers involved, without their order."""
        return frozenset(self.priority)

    def validate_for(self, allowed: Iterable[str]) -> Composition:
        """Check that every controller belongs to ``allowed`` (an action's set); return self."""
        allowed = _ordered(allowed, "validate_for")
        _check_strings(allowed)
        allowed = set(allowed)
        unknown = [name for name in self.priority if name not in allowed]
        if unknown:
            raise ControllerError(
                f"Composition '{self.label}' uses {', '.join(map(repr, unknown))}, "
                f"which the action does not allow (allowed: {', '.join(sorted(allowed))})."
            )
        return self

    def __len__(self) -> int:
        return len(self.priority)

    def __iter__(self) -> Iterator[str]:
        return iter(self.priority)

    def __str__(self) -> str:
        return self.label


@dataclass(frozen=True, slots=True)
class Chain:
    """Compositions run in turn, ``stages`` first to last (at least two)."""

    stages: tuple[Composition, ...]

    def __post_init__(self) -> None:
        stages = self.stages
        if isinstance(stages, str) or not isinstance(stages, Iterable):
            raise ControllerError(f"a Chain takes a tuple of Compositions, not {stages!r}.")
        stages = tuple(stages)
        if not all(isinstance(c, Composition) for c in stages):
            raise ControllerError("a chain's stages must be Compositions.")
        if not 2 <= len(stages) <= MAX_STAGES:
            raise ControllerError(f"a chain has 2 to {MAX_STAGES} stages, not {len(stages)}.")
        object.__setattr__(self, "stages", stages)

    @classmethod
    def parse(cls, text: str | Chain) -> Chain:
        """Read a label, ``"escape → rot ◁ pos"`` (or with ``->``)."""
        if isinstance(text, Chain):
            return text
        if not isinstance(text, str):
            raise ControllerError(f"a chain is a label, not {type(text).__name__}.")
        return cls(tuple(Composition.parse(part) for part in _CHAIN_SPLIT.split(text)))

    @property
    def label(self) -> str:
        """The stages' labels, first to last: ``"escape → rot ◁ pos"``."""
        return CHAIN_SEPARATOR.join(c.label for c in self.stages)

    @property
    def priority(self) -> tuple[str, ...]:
        """The stages' labels in order: what an estimate of the chain records."""
        return tuple(c.label for c in self.stages)

    @property
    def controllers(self) -> frozenset[str]:
        """Every controller of every stage."""
        return frozenset().union(*(c.controllers for c in self.stages))

    def __str__(self) -> str:
        return self.label


def parse_entry(text: str | Sequence[str] | Composition | Chain) -> Composition | Chain:
    """An action-space entry from its label: a chain if it has ``→`` (or ``->``), else a
    composition (`Composition.parse`)."""
    if isinstance(text, Composition | Chain):
        return text
    if isinstance(text, str) and _CHAIN_SPLIT.search(text):
        return Chain.parse(text)
    return Composition.parse(text)


def entry_of(label: str, priority: Sequence[str]) -> Composition | Chain:
    """The entry an estimate records as (label, priority): a chain's priority is its stages'
    labels, a composition's its controller names, highest first."""
    if isinstance(label, str) and _CHAIN_SPLIT.search(label):
        return Chain(tuple(Composition.parse(stage) for stage in priority))
    return Composition(tuple(priority))


def permutations_of(names: Iterable[str]) -> list[Composition]:
    """All orderings of exactly ``names``: 2 for two controllers, 6 for three."""
    names = _ordered(names)
    _check_strings(names)
    _check_names(names, what=f"controller set {_show(names)}")
    return [Composition(p) for p in itertools.permutations(names)]


def all_compositions(names: Iterable[str], sizes: Iterable[int] | None = None) -> list[Composition]:
    """The paper's action space A: permutations of every non-empty subset of ``names``.

    ``sizes`` restricts the subset sizes (default 1 .. min(len(names), 4)). The order is
    deterministic: by size, then subsets in the order of ``names`` (sets are sorted first),
    then permutations; for three controllers that is 3 + 6 + 6 = 15 compositions.
    """
    names = _ordered(names)
    if not names:
        raise ControllerError("An action space needs at least one controller.")
    _check_strings(names)
    _check_names(names, what="controller set", limit=False)
    top = min(len(names), MAX_CONTROLLERS)
    sizes = range(1, top + 1) if sizes is None else sorted(set(sizes))
    for size in sizes:
        if not 1 <= size <= top:
            raise ControllerError(f"Composition size {size} is outside 1..{top}.")
    return [
        Composition(perm)
        for size in sizes
        for subset in itertools.combinations(names, size)
        for perm in itertools.permutations(subset)
    ]


def _ordered(names: Iterable[str], who: str = "a controller set") -> tuple[str, ...]:
    if isinstance(names, str):
        return (names,)
    if isinstance(names, set | frozenset):
        _check_strings(tuple(names))
        return tuple(sorted(names))
    if not isinstance(names, Iterable) or isinstance(names, bytes):
        raise ControllerError(f"{who} takes a sequence of controller names, not {names!r}.")
    return tuple(names)


def _show(names: Sequence[str]) -> str:
    return "[" + ", ".join(map(repr, names)) + "]"


def _check_strings(names: Sequence[object]) -> None:
    for name in names:
        if not isinstance(name, str):
            raise ControllerError(f"Controller names must be strings, got {name!r}.")


def _check_names(names: Sequence[str], what: str, limit: bool = True) -> None:
    """Raise ControllerError on empty, non-identifier, repeated or too many names."""
    if not names:
        raise ControllerError(f"The {what} is empty.")
    for name in names:
        if not name:
            raise ControllerError(f"The {what} contains an empty controller name.")
        if not name.isidentifier():
            raise ControllerError(f"{name!r} in the {what} is not a valid controller name.")
    seen = set()
    for name in names:
        if name in seen:
            raise ControllerError(f"The {what} repeats controller {name!r}.")
        seen.add(name)
    if limit and len(names) > MAX_CONTROLLERS:
        raise ControllerError(
            f"The {what} has {len(names)} controllers; at most {MAX_CONTROLLERS} compose."
        )
