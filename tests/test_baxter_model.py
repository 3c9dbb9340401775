"""Baxter's converted-model cache: built once, rebuilt when corrupt, safe under races."""

import hashlib
import json
import os
import re
import subprocess
import sys

import pytest

from ccb.models import baxter


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CCB_CACHE_DIR", str(tmp_path))
    baxter.baxter_model.cache_clear()
    yield tmp_path
    baxter.baxter_model.cache_clear()


def test_the_cache_holds_obj_meshes_and_a_urdf_that_names_no_dae(fresh_cache):
    model = baxter.baxter_model()
    text = model.urdf.read_text()
    referenced = set(re.findall(r'filename="([^"]+)"', text))
    assert ".DAE" not in text and len(referenced) == 17  # the URDF's distinct meshes
    assert all((model.urdf.parent / f).is_file() and f.endswith(".obj") for f in referenced)
    assert 0.9 < model.base_height < 0.95  # [m] the pedestal's foot stands on the floor
    assert model.effort_limits["right_s0"] == 50.0 and model.effort_limits["right_w2"] == 15.0


def test_a_corrupt_cache_is_rebuilt(fresh_cache):
    model = baxter.baxter_model()
    mesh = next(model.urdf.parent.glob("meshes/torso/*.obj"))
    mesh.write_text("garbage")  # a truncated file no longer matches the manifest
    baxter.baxter_model.cache_clear()
    rebuilt = baxter.baxter_model()
    assert mesh.stat().st_size > 1000
    manifest = json.loads((rebuilt.urdf.parent / "manifest.json").read_text())
    digest = hashlib.sha256(mesh.read_bytes()).hexdigest()
    assert manifest["files"][mesh.relative_to(rebuilt.urdf.parent).as_posix()] == digest


def test_two_processes_building_the_cache_at_once_leave_it_whole(fresh_cache):
    code = "from ccb.models.baxter import baxter_model; print(baxter_model().urdf)"
    env = {**os.environ, "CCB_CACHE_DIR": str(fresh_cache)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outputs = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert outputs[0] == outputs[1]
    assert baxter._read_manifest(baxter.baxter_model().urdf.parent) is not None
    assert not [p for p in fresh_cache.iterdir() if ".tmp-" in p.name or ".stale-" in p.name]
