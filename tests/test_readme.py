"""The README's commands, as a new user runs them, each at a small size.

Every fenced block is read in its section's order: a ``yaml file=NAME`` block is saved as
NAME (the robot how-to's `ur5.yaml`); a ``python`` block is saved as a script and run as
written; a ``sh`` block runs in bash, in a fresh directory holding copies of `examples/` and
`results/`, with `ccb` on the PATH shrunk to small sizes (`--walkouts` at most 2, `--trials`
1). Under "Results" a command that makes a shipped table or trial would take hours: each is
parsed and its files checked as `ccb` checks them before any work, without running. The
"Install" block is `make` itself, which CI runs; ``text`` blocks are synopses, not commands.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```", re.S | re.M)
SHRINK = {"--walkouts": 2, "--trials": 1}  # flag -> the most a README command runs here
RUN_TIMEOUT = 600  # [s] per block; the slowest runs one assembly trial and a few walkouts

# `ccb` as the README's commands meet it: the real one, with sizes capped; under Results,
# parsed and checked only (CCB_README_DRY).
WRAPPER = """\
import os, sys
from pathlib import Path

SHRINK = {shrink!r}
args = sys.argv[1:]
for i, arg in enumerate(args[:-1]):
    if arg in SHRINK:
        args[i + 1] = str(min(int(args[i + 1]), SHRINK[arg]))
if not os.environ.get("CCB_README_DRY"):
    os.execv(sys.executable, [sys.executable, "-m", "ccb.cli", *args])
from ccb.cli import _check_files, build_parser
from ccb.errors import CcbError

try:
    parsed = build_parser().parse_args(args)
    _check_files(parsed)
    named = [*(getattr(parsed, "estimates", None) or ()), getattr(parsed, "scenario", None)]
    for path in named:
        if path is not None and not Path(path).is_file():
            raise CcbError(f"{{path}} is not a file")
except CcbError as e:
    sys.exit(f"ccb: error: {{e}}")
"""


def sections() -> list[tuple[str, str, str, str]]:
    """(section, language, info, text) of every fenced block, in the README's order."""
    text = README.read_text(encoding="utf-8")
    heads = [(m.start(), m.group(1)) for m in re.finditer(r"^## (.+)$", text, re.M)]
    blocks = []
    for m in FENCE.finditer(text):
        section = [name for start, name in heads if start < m.start()][-1:] or [""]
        blocks.append((section[0], m.group(1), m.group(2).strip(), m.group(3)))
    return blocks


BLOCKS = sections()
RUN = [(s, lang, body) for s, lang, info, body in BLOCKS if lang in ("sh", "python")]
RUN = [b for b in RUN if b[0] != "Install"]


def block_id(block) -> str:
    section, lang, body = block
    first = body.strip().splitlines()[0]
    return f"{section}: {first[:48]}"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A user's directory: the examples and results, every `file=` block saved, and a `ccb`
    with sizes capped first on the PATH."""
    where = tmp_path_factory.mktemp("readme")
    for name in ("examples", "results"):
        shutil.copytree(ROOT / name, where / name)
    for *_, info, body in BLOCKS:
        match = re.fullmatch(r"file=(\S+)", info)
        if match:
            (where / match.group(1)).write_text(body, encoding="utf-8")
    bin_dir = where / "bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "ccb"
    wrapper.write_text(f"#!{sys.executable}\n" + WRAPPER.format(shrink=SHRINK))
    wrapper.chmod(0o755)
    return where


def run_in(workdir: Path, argv: list[str], dry: bool) -> subprocess.CompletedProcess:
    env = dict(os.environ, PATH=f"{workdir / 'bin'}{os.pathsep}{Path(sys.executable).parent}"
               f"{os.pathsep}{os.environ.get('PATH', '')}")  # fmt: skip
    env.pop("CCB_README_DRY", None)
    if dry:
        env["CCB_README_DRY"] = "1"
    # Its own process group: a block's background jobs (the Dask scheduler) end with it. No
    # stdin: a live Meshcat view (`--meshcat`) closes at its end instead of waiting for Enter.
    process = subprocess.Popen(
        argv, cwd=workdir, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        out, err = process.communicate(timeout=RUN_TIMEOUT)
    finally:
        try:
            os.killpg(process.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    return subprocess.CompletedProcess(argv, process.returncode, out, err)


def test_the_readme_has_the_blocks_a_newcomer_follows():
    sections_run = {section for section, *_ in RUN}
    assert {"A five-minute tour", "How-tos", "Results"} <= sections_run
    assert any(lang == "python" for _, lang, _ in RUN)
    assert any(info == "file=ur5.yaml" for *_, info, _ in BLOCKS)


@pytest.mark.parametrize("block", RUN, ids=[block_id(b) for b in RUN])
def test_a_readme_block_runs(block, workdir):
    section, lang, body = block
    if lang == "python":
        script = workdir / "readme_snippet.py"
        script.write_text(textwrap.dedent(body), encoding="utf-8")
        argv = [sys.executable, str(script)]
    else:
        argv = ["bash", "-euo", "pipefail", "-c", body]
    done = run_in(workdir, argv, dry=section == "Results")
    assert done.returncode == 0, f"{body}\n--- stdout\n{done.stdout}\n--- stderr\n{done.stderr}"
    assert "Traceback" not in done.stderr, done.stderr
