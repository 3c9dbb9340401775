"""The tuned malloc (`ccb.malloc`): the `ccb` command and worker processes start with it, and a
user's own GLIBC_TUNABLES is kept."""

import os
import subprocess
import sys

import pytest

from ccb import malloc

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="glibc tunables: Linux only")

# The environment this process was started with (os.environ edits do not change it).
STARTED_WITH = "print(b'GLIBC_TUNABLES=' in open('/proc/self/environ', 'rb').read())"


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k != "GLIBC_TUNABLES"}
    return {**env, **extra}


def _run(code: str, env: dict) -> str:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    ).stdout.strip()


def test_the_command_re_executes_itself_once_with_the_tuned_malloc():
    code = f"from ccb.malloc import reexec_tuned; reexec_tuned(); {STARTED_WITH}"
    assert _run(STARTED_WITH, _env()) == "False"
    assert _run(code, _env()) == "True"
    shown = "import os; from ccb.malloc import reexec_tuned; reexec_tuned(); "
    assert _run(shown + "print(os.environ['GLIBC_TUNABLES'])", _env()) == malloc.TUNABLES


def test_a_users_tunables_are_kept():
    mine = "glibc.malloc.tcache_count=3"
    shown = "import os; from ccb.malloc import reexec_tuned, tune_children; reexec_tuned(); "
    shown += "tune_children(); print(os.environ['GLIBC_TUNABLES'])"
    assert _run(shown, _env(GLIBC_TUNABLES=mine)) == mine


def test_the_worker_pool_starts_with_the_tuned_malloc(monkeypatch):
    from ccb.diagrams import runner

    monkeypatch.delenv("GLIBC_TUNABLES", raising=False)
    context = runner._pool_context()
    assert os.environ["GLIBC_TUNABLES"] == malloc.TUNABLES
    with context.Pool(1) as pool:  # a process of the pool's start method
        assert pool.apply(os.getenv, ("GLIBC_TUNABLES",)) == malloc.TUNABLES
