"""Scene files: the samples load and bake; mistakes are reported with their key before any work."""

from pathlib import Path

import pytest

from flowtex.bake import bake
from flowtex.errors import FlowtexError
from flowtex.primitives import uv_sphere
from flowtex.scene import Rotation, Scene, load_scene

SAMPLES = sorted((Path(__file__).parent.parent / "samples").glob("*.toml"))


def test_there_are_samples():
    assert len(SAMPLES) >= 3


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.stem)
def test_sample_scene_loads_and_bakes(path, tmp_path):
    scene = load_scene(path)
    assert path.read_text().startswith("# "), "each sample says in one line what it shows"
    scene.frames, scene.resolution, scene.particle_count = 2, 48, 150
    result = bake(uv_sphere(), scene, out_dir=tmp_path, device="cpu")
    assert result.report["status"] == "finished"
    assert ("rotation" in result.report["passes"]) == (scene.rotation is not None)
    assert ("obstacles" in result.report["passes"]) == bool(scene.obstacles)


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text,key", [
    ("framez = 3", "framez"),
    ("frames = 'many'", "frames"),
    ("frames = 0", "frames"),
    ("[[fluids]]\nviscosity = -1", "fluids[0].viscosity"),
    ("[[fluids]]\nname = 'x'\n[fluids.source]\nkind = 'cone'", "fluids[0].source.kind"),
    ("[[obstacles]]\nkind = 'mask'\nimage = 'missing.png'", "obstacles[0].image"),
    ("maps = ['colour']", "maps"),
    ("frames = [", "TOML"),
])
def test_scene_mistakes_name_their_key(tmp_path, text, key):
    with pytest.raises(FlowtexError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_scene(write(tmp_path, text))


def test_rotation_turns_gravity_in_the_model_frame():
    from flowtex.simulation import gravity_in_model

    rotation = Rotation(axis=(0.0, 0.0, 1.0), degrees_per_second=90.0, start=0.0)
    g = gravity_in_model((0.0, -1.0, 0.0), rotation, 1.0)
    # the model turned +90 degrees about z: its own x axis now points up, so world down is model -x
    assert g == pytest.approx((-1.0, 0.0, 0.0), abs=1e-12)
    assert gravity_in_model((0.0, -1.0, 0.0), rotation, 0.0) == pytest.approx((0.0, -1.0, 0.0))


def test_default_scene_is_valid():
    Scene().validate()
