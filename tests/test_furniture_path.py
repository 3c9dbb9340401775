"""Pieces from outside the package: the search path, the CLI's --furniture-path and
CCB_FURNITURE_PATH, and workers that build a piece from its spec alone."""

import json
import os

import pytest
from clitools import ccb, refused
from pieces import one_legged
from pydrake.multibody.plant import MultibodyPlant

from ccb.errors import ModelError
from ccb.models.furniture import (
    SHIPPED_DIR,
    add_furniture,
    furniture_dirs,
    furniture_names,
    load_furniture,
    make_parser,
)


def test_a_piece_outside_the_package_loads_with_its_own_name(tmp_path):
    one_legged(tmp_path)
    spec = load_furniture("bench", [tmp_path])
    assert [p.name for p in spec.parts] == ["top", "leg0"]
    assert spec.source == str(tmp_path / "bench.yaml")
    assert furniture_names([tmp_path])[-1] == "bench"
    assert "bench" not in furniture_names()
    plant = MultibodyPlant(0.0)
    instances = add_furniture(plant, make_parser(plant), spec)
    assert plant.GetModelInstanceName(instances["leg0"]) == "bench::leg0"


def test_an_edited_piece_is_read_again(tmp_path):
    one_legged(tmp_path)
    before = load_furniture("bench", [tmp_path])
    path = tmp_path / "bench.yaml"
    path.write_text(path.read_text().replace("footprint_radius: 0.035", "footprint_radius: 0.04"))
    after = load_furniture("bench", [tmp_path])
    assert after.part("leg0").footprint_radius == 0.04
    assert after.fingerprint != before.fingerprint


def test_the_search_path_order_and_its_errors(tmp_path, monkeypatch):
    a, b = one_legged(tmp_path / "a", "bench"), one_legged(tmp_path / "b", "stump")
    monkeypatch.setenv("CCB_FURNITURE_PATH", f"{b}::{a}")  # an empty entry is skipped
    assert furniture_dirs([a]) == (SHIPPED_DIR, a, b)  # a directory named twice counts once
    assert furniture_names()[-2:] == ("stump", "bench")
    one_legged(tmp_path / "c", "table")
    with pytest.raises(ModelError, match="the furniture 'table' is in both .* rename one"):
        load_furniture("table", [tmp_path / "c"])
    monkeypatch.setenv("CCB_FURNITURE_PATH", str(tmp_path / "missing"))
    with pytest.raises(ModelError, match=r"missing' \(CCB_FURNITURE_PATH\) is not a directory"):
        furniture_names()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda y, s: (y.replace("name: bench", "name: chair"), s), "must be named 'bench'"),
        (lambda y, s: (y + "colour: red\n", s), "has unknown keys: colour"),
        (lambda y, s: (y, s.replace('"bench"', '"other"', 1)), "top-level <model name='bench'>"),
        (lambda y, s: (y, s[:200]), "cannot read the furniture model"),
        (lambda y, s: (y.replace("action: screw", "action: Screw!"), s), "malformed action"),
    ],
)
def test_a_malformed_piece_is_one_model_error(tmp_path, edit, message):
    one_legged(tmp_path)
    yaml_path, sdf_path = tmp_path / "bench.yaml", tmp_path / "bench.sdf"
    text, sdf = edit(yaml_path.read_text(), sdf_path.read_text())
    yaml_path.write_text(text)
    sdf_path.write_text(sdf)
    with pytest.raises(ModelError, match=message):
        load_furniture("bench", [tmp_path])


def test_a_relative_mesh_uri_is_made_absolute(tmp_path):
    one_legged(tmp_path)
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "knob.obj").write_text(
        "v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    )
    sdf = (tmp_path / "bench.sdf").read_text()
    knob = (
        '<visual name="knob"><geometry><mesh><uri>meshes/knob.obj</uri></mesh></geometry>'
        "</visual></link>"
    )
    (tmp_path / "bench.sdf").write_text(sdf.replace("</link>", knob, 1))
    spec = load_furniture("bench", [tmp_path])
    assert (tmp_path / "meshes" / "knob.obj").resolve().as_uri() in spec.sdf
    plant = MultibodyPlant(0.0)
    add_furniture(plant, make_parser(plant), spec)  # Drake finds the mesh from the string


def test_the_cli_plans_a_piece_from_the_path_or_the_environment(tmp_path):
    one_legged(tmp_path)
    out = ccb("plan", "bench", "--furniture-path", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "(pick-up leg0)\n(screw leg0 top)\n2 actions for bench" in out.stdout
    env = {**os.environ, "CCB_FURNITURE_PATH": str(tmp_path)}
    by_env = ccb("plan", "bench", env=env)
    assert by_env.stdout.split(" in ")[0] == out.stdout.split(" in ")[0]  # not the timing
    refused(ccb("plan", "bench"), "unknown furniture 'bench'; choose one of: stool")
    refused(ccb("plan", "bench", "--furniture-path", str(tmp_path / "no")), "is not a directory")


def test_two_workers_estimate_a_piece_they_were_never_told_the_path_of(tmp_path):
    """The process-pool workers start without --furniture-path: they build from the spec."""
    one_legged(tmp_path / "pieces")
    out = ccb(
        "estimate", "screw", "--furniture", "bench", "--furniture-path",
        str(tmp_path / "pieces"), "--workers", "2", "--walkouts", "2", "--steps", "3",
        "--fidelity", "kinematic", "--quiet", "--json", str(tmp_path / "e.json"),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "e.json").read_text())
    assert sum(e["n"] for e in summary["estimates"]) == 2 * 6  # 2 per screw composition


def test_a_piece_outside_the_package_assembles(tmp_path):
    one_legged(tmp_path / "pieces")
    out = ccb(
        "assemble", "bench", "--furniture-path", str(tmp_path / "pieces"), "--quiet",
        "--json", str(tmp_path / "a.json"), timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    (trial,) = json.loads((tmp_path / "a.json").read_text())["trials"]
    assert trial["plan"] == ["(pick-up leg0)", "(screw leg0 top)"]
    assert trial["success"], trial["failure"]
