"""The how-to of models/furniture/FORMAT.md, followed as written: its lamp loads, plans,
stands in the station and assembles."""

import json
import re

from clitools import ccb

from ccb.models.furniture import SHIPPED_DIR, load_furniture
from ccb.pddl import plan

HOWTO = (SHIPPED_DIR / "FORMAT.md").read_text().split("## How to: a piece from primitives")[1]


def block(language: str) -> str:
    """The how-to's first fenced block in `language`, unindented."""
    (body,) = re.findall(rf"```{language}\n(.*?)```", HOWTO, re.S)[:1]
    return "\n".join(line[3:] for line in body.splitlines()) + "\n"


def test_the_howto_lamp_plans_and_assembles(tmp_path):
    (tmp_path / "lamp.sdf").write_text(block("xml"))
    (tmp_path / "lamp.yaml").write_text(block("yaml"))
    spec = load_furniture("lamp", [tmp_path])
    assert [str(a) for a in plan(spec).actions] == ["(pick-up pole)", "(screw pole base)"]
    out = ccb(
        "assemble", "lamp", "--furniture-path", str(tmp_path), "--quiet",
        "--json", str(tmp_path / "a.json"), timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    (trial,) = json.loads((tmp_path / "a.json").read_text())["trials"]
    assert trial["success"], trial["failure"]
