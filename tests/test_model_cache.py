"""The converted-model cache (`ccb.models.model_cache`): built once, rebuilt when corrupt,
safe under races; for any URDF a robot description names (Baxter's and the Panda's here)."""

import hashlib
import json
import os
import re
import subprocess
import sys

import pytest

from ccb.models import model_cache
from ccb.models.robot import load_robot

BAXTER = load_robot("baxter").model  # package://example-robot-data/.../baxter.urdf
PANDA = load_robot("panda").model


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CCB_CACHE_DIR", str(tmp_path))
    model_cache._converted.cache_clear()
    yield tmp_path
    model_cache._converted.cache_clear()


def test_the_cache_holds_obj_meshes_and_a_urdf_that_names_no_dae(fresh_cache):
    model = model_cache.converted_model(BAXTER)
    assert model.urdf.parent.parent == fresh_cache and model.urdf.name == "baxter.urdf"
    assert re.fullmatch(r"baxter-[0-9a-f]{12}", model.urdf.parent.name)
    text = model.urdf.read_text()
    referenced = set(re.findall(r'filename="([^"]+)"', text))
    assert ".DAE" not in text and len(referenced) == 17  # the URDF's distinct meshes
    assert all((model.urdf.parent / f).is_file() and f.endswith(".obj") for f in referenced)
    assert not any(f.startswith(("/", "package:", "file:")) for f in referenced)  # relative
    assert model.effort_limits["right_s0"] == 50.0 and model.effort_limits["right_w2"] == 15.0


def test_the_baxter_description_stands_the_pedestal_on_the_floor(fresh_cache):
    """The base height moved from the cache into baxter.yaml: the pedestal's collision mesh
    (the convex hull of the DAE, so the same lowest point) touches z = 0."""
    import trimesh

    model = model_cache.converted_model(BAXTER)
    hull = model.urdf.parent / "robots/baxter_description/meshes/base/pedestal_link_collision.obj"
    lowest = trimesh.load(hull, force="mesh").vertices[:, 2].min()
    assert load_robot("baxter").base_pose.xyz[2] + lowest == pytest.approx(0.0, abs=1e-6)


def test_another_robot_gets_a_cache_directory_of_its_own(fresh_cache):
    baxter, panda = (model_cache.converted_model(m) for m in (BAXTER, PANDA))
    assert panda.urdf.parent != baxter.urdf.parent and panda.urdf.name == "panda.urdf"
    text = panda.urdf.read_text()
    referenced = set(re.findall(r'filename="([^"]+)"', text))
    assert referenced and all(f.endswith(".obj") for f in referenced)
    assert all((panda.urdf.parent / f).is_file() for f in referenced)
    assert model_cache._read_manifest(panda.urdf.parent, "panda") is not None
    assert model_cache.converted_model(PANDA) == panda  # memoised: no rebuild


def test_a_corrupt_cache_is_rebuilt(fresh_cache):
    model = model_cache.converted_model(BAXTER)
    mesh = next(model.urdf.parent.glob("robots/baxter_description/meshes/torso/*.obj"))
    mesh.write_text("garbage")  # a truncated file no longer matches the manifest
    model_cache._converted.cache_clear()
    rebuilt = model_cache.converted_model(BAXTER)
    assert mesh.stat().st_size > 1000
    manifest = json.loads((rebuilt.urdf.parent / "manifest.json").read_text())
    digest = hashlib.sha256(mesh.read_bytes()).hexdigest()
    assert manifest["files"][mesh.relative_to(rebuilt.urdf.parent).as_posix()] == digest


def test_two_processes_building_the_cache_at_once_leave_it_whole(fresh_cache):
    code = (
        "from ccb.models.model_cache import converted_model; "
        f"print(converted_model({BAXTER!r}).urdf)"
    )
    env = {**os.environ, "CCB_CACHE_DIR": str(fresh_cache)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outputs = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert outputs[0] == outputs[1]
    target = model_cache.converted_model(BAXTER).urdf.parent
    assert str(target / "baxter.urdf") == outputs[0]
    assert model_cache._read_manifest(target, "baxter") is not None
    assert not [p for p in fresh_cache.iterdir() if ".tmp-" in p.name or ".stale-" in p.name]


def test_a_model_that_is_no_file_or_of_another_package_is_a_model_error(fresh_cache):
    from ccb.errors import ModelError

    with pytest.raises(ModelError, match="is not a file"):
        model_cache.converted_model("package://example-robot-data/robots/none/none.urdf")
    with pytest.raises(ModelError, match="only package://example-robot-data/ is known"):
        model_cache.converted_model("package://other/robot.urdf")
