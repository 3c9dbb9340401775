"""The command line as a user runs it: a `ccb` subprocess, and the one-sentence refusal."""

import subprocess
import sys


def ccb(*args, timeout=300, **kw) -> subprocess.CompletedProcess:
    """Run `ccb ARGS` in a fresh interpreter; text output captured."""
    return subprocess.run(
        [sys.executable, "-m", "ccb.cli", *args], capture_output=True, text=True,
        timeout=timeout, **kw,
    )  # fmt: skip


def refused(out: subprocess.CompletedProcess, *words: str) -> str:
    """The one line of a refusal (exit 2, no traceback), holding every one of `words`."""
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]
