"""Scene files: the samples load and bake; mistakes are reported with their key before any work."""

from pathlib import Path

import numpy as np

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


def start_positions(scene: Scene, mesh):
    from flowtex.particles import seed_particles
    from flowtex.surface import Surface

    surface = Surface.from_mesh(mesh, device="cpu")
    model, state = seed_particles(surface, scene)
    return model, state.particle_x.numpy(), state.particle_face.numpy(), state.particle_bary.numpy()


def test_fluid_starts_inside_its_sphere_source():
    from flowtex.scene import Fluid, Source

    source = Source(kind="sphere", center=(1.0, 0.0, 0.0), radius=0.4)
    _, x, _, _ = start_positions(Scene(particle_count=200, fluids=[Fluid(source=source)]), uv_sphere())
    assert len(x) > 150
    assert np.all(np.linalg.norm(x - (1.0, 0.0, 0.0), axis=1) <= 0.4 + 1e-9)


def test_fluid_starts_inside_its_uv_rectangle():
    from flowtex.scene import Fluid, Source

    mesh = uv_sphere()
    rect = Source(kind="uv_rect", rect=(0.25, 0.4, 0.5, 0.6))
    _, _, face, bary = start_positions(Scene(particle_count=200, fluids=[Fluid(source=rect)]), mesh)
    uv = np.einsum("nk,nkd->nd", bary, mesh.face_uvs[face])
    assert np.all((uv[:, 0] >= 0.25) & (uv[:, 0] <= 0.5) & (uv[:, 1] >= 0.4) & (uv[:, 1] <= 0.6))


def test_fluid_starts_on_white_of_a_mask_image(tmp_path):
    from PIL import Image

    from flowtex.scene import Fluid, Source

    mask = np.zeros((64, 64), dtype=np.uint8)
    mask[:, 32:] = 255  # white where u > 0.5
    Image.fromarray(mask).save(tmp_path / "mask.png")
    mesh = uv_sphere()
    source = Source(kind="mask", image=tmp_path / "mask.png")
    _, _, face, bary = start_positions(Scene(particle_count=200, fluids=[Fluid(source=source)]), mesh)
    uv = np.einsum("nk,nkd->nd", bary, mesh.face_uvs[face])
    assert len(uv) > 100 and np.all(uv[:, 0] >= 0.5 - 1.0 / 64)


def test_no_fluid_starts_inside_an_obstacle():
    from flowtex.scene import Obstacle

    obstacle = Obstacle(kind="box", lower=(-0.3, 0.8, -0.3), upper=(0.3, 1.1, 0.3))
    _, x, _, _ = start_positions(Scene(particle_count=300, obstacles=[obstacle]), uv_sphere())
    inside = np.all((x > obstacle.lower) & (x < obstacle.upper), axis=1)
    assert len(x) > 200 and not inside.any()


def test_several_fluids_start_in_separate_patches_at_the_top():
    from flowtex.scene import Fluid

    model, x, _, _ = start_positions(Scene(particle_count=600, fluids=[Fluid(), Fluid(), Fluid()]), uv_sphere())
    fluid = model.particle_fluid.numpy()
    centers = np.array([x[fluid == f].mean(axis=0) for f in range(3)])
    assert np.all(centers[:, 1] > 0.6), "every patch near the top"
    gaps = [np.linalg.norm(centers[a] - centers[b]) for a, b in ((0, 1), (0, 2), (1, 2))]
    assert min(gaps) > 0.3
