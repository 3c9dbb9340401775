"""Compile ccb's numba kernels once, ahead of the first run: ``python -m ccb.warmup``.

The kernels (`ccb.chain_kernel`, `ccb.nullspace_kernel`, `ccb.task_kernel`) are
``@njit(cache=True)``: numba compiles each one for the argument types of its first call and
keeps the machine code in ``__pycache__``, so only a cold cache compiles (about a minute on
two cores). `make`'s setup runs this module so that a first ``ccb`` command starts at once.
It compiles by running what the commands run, at the smallest size: for an insert and a
screw, one short compose and one walkout of each fidelity and method, so the cached
signatures are exactly the ones the commands call (numba keys them by dtype, layout and
read-only flag).

`announce_compiles` is why a cold cache is not silent: the kernel modules call it on import,
and the first compile of a ccb kernel in a process prints one line on stderr.
"""

from __future__ import annotations

import sys

from numba.core import event

NOTICE = "compiling ccb's kernels once (about a minute)..."

_listener = None

# One composition per goal type: frame goals (read-only packed arrays) and the screw's joint
# goal (a writable vector) are different signatures to numba.
_PATHS = (("swivel_chair", "insert", "pos ◁ rot"), ("table", "screw", "pos ◁ rot ◁ screw"))


class _Notice(event.Listener):
    """Prints `NOTICE` once, when numba starts compiling a ccb function (a cache miss: numba
    fires "numba:compile" only for code it does not find in its cache)."""

    def __init__(self) -> None:
        self.shown = False

    def on_start(self, ev: event.Event) -> None:
        if self.shown or not _is_ccb(ev.data.get("dispatcher")):
            return
        self.shown = True
        from tqdm import tqdm

        tqdm.write(NOTICE, file=sys.stderr)  # above a live progress bar, not inside it

    def on_end(self, ev: event.Event) -> None:
        pass


def _is_ccb(dispatcher) -> bool:
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module.startswith("ccb.")


def announce_compiles() -> None:
    """Register the one-line compile notice (once per process; the kernel modules call it)."""
    global _listener
    if _listener is None:
        _listener = _Notice()
        event.register("numba:compile", _listener)


def warm_up() -> None:
    """Run each compiled path once at the smallest size, compiling what the cache lacks."""
    from ccb.diagrams.compose import run_compose
    from ccb.diagrams.runner import run_walkouts
    from ccb.diagrams.scenario import Scenario
    from ccb.diagrams.walkout import WalkoutConfig

    for furniture, action, label in _PATHS:
        run_compose(Scenario(furniture=furniture), action, label, steps=3)
        for fidelity in ("kinematic", "dynamic"):
            config = WalkoutConfig(furniture=furniture, action=action, fidelity=fidelity, steps=3)
            for method in ("walkout", "pointwise"):
                run_walkouts(config, [label], 1, 0, method=method, workers=1, progress=False)


if __name__ == "__main__":
    warm_up()
