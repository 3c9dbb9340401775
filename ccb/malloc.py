"""glibc's malloc, tuned for Drake's many small allocations a step.

Why: a walkout plant step (SAP) allocates and frees hundreds of small blocks. glibc keeps 7
freed blocks per size in a thread's cache by default, so most of them take the slower arena
path (``malloc_consolidate``, ``_int_free``: about a fifth of a step's profile). With a
larger cache and fast bins (`TUNABLES`) a walkout runs about 15 % faster (measured: 63
against 55 dynamic walkouts/s on one core). glibc reads ``GLIBC_TUNABLES`` once, when a
process starts, so ccb sets it where it starts processes: its worker pool
(`ccb.diagrams.runner`) and the ``ccb`` command, which re-executes itself once with it
(`reexec_tuned`). A ``GLIBC_TUNABLES`` the user set is kept as it is; other C libraries
ignore it. A notebook's kernel keeps its own malloc, but its worker pool is tuned.
"""

from __future__ import annotations

import os
import sys

TUNABLES = "glibc.malloc.tcache_count=1000:glibc.malloc.mxfast=160"  # [blocks], [bytes]


def tune_children() -> None:
    """Processes started from now on (a worker pool) get the tuned malloc, unless the
    user has set ``GLIBC_TUNABLES``."""
    os.environ.setdefault("GLIBC_TUNABLES", TUNABLES)


def reexec_tuned() -> None:
    """Re-execute this process (the ``ccb`` command) with the tuned malloc, once: only on
    Linux, and only if ``GLIBC_TUNABLES`` is unset (so never twice)."""
    if sys.platform != "linux" or "GLIBC_TUNABLES" in os.environ:
        return
    tune_children()
    os.execv(sys.executable, sys.orig_argv)
