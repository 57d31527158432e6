"""Scene files: the samples load and bake; mistakes are reported with their key before any work."""

from pathlib import Path

import numpy as np

import pytest

from flowtex.bake import bake
from flowtex.errors import FlowtexError
from flowtex.primitives import uv_sphere
from flowtex.scene import Rotation, Scene
from flowtex.scene_file import load_scene

SAMPLES = sorted((Path(__file__).parent.parent / "samples").glob("*.toml"))


def test_there_are_samples():
    assert len(SAMPLES) >= 3


def sample_mesh(path: Path, monkeypatch):
    """The mesh a sample's ``# mesh:`` line names (relative to the repository; the gallery's
    reading of the line), where it is there, else a UV sphere: a source placed on that mesh must
    cover part of it."""
    monkeypatch.syspath_prepend(str(path.parent.parent / "docs"))
    from make_gallery import read_sample

    named = read_sample(path).mesh
    if named is not None and (path.parent.parent / named).is_file():
        return path.parent.parent / named
    return uv_sphere()


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.stem)
def test_sample_scene_loads_and_bakes(path, tmp_path, monkeypatch):
    scene = load_scene(path)
    assert path.read_text().startswith("# "), "each sample says in one line what it shows"
    # "auto": a field map below what its kernels need makes the bake "unstable" (flowtex.indicators)
    scene.frames, scene.resolution, scene.particle_count, scene.field_resolution = 2, 48, 150, "auto"
    result = bake(sample_mesh(path, monkeypatch), scene, out_dir=tmp_path, device="cpu")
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
    assert g == pytest.approx((-1.0, 0.0, 0.0), abs=1e-6)
    assert gravity_in_model((0.0, -1.0, 0.0), rotation, 0.0) == pytest.approx((0.0, -1.0, 0.0), abs=1e-6)


def test_default_scene_is_valid():
    Scene().validate()


def start_positions(scene: Scene, mesh):
    from flowtex.particles import seed_particles
    from flowtex.surface import Surface

    surface = Surface.from_mesh(mesh, device="cpu")
    model, state = seed_particles(surface, scene)
    # positions in mesh units, as the scenes give their sources and obstacles
    x = state.particle_x.numpy() * surface.stats.length_unit
    return model, x, state.particle_face.numpy(), state.particle_bary.numpy()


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


# ---------------------------------------------------------------- where a mistake is, and what is allowed


def load_error(tmp_path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(FlowtexError) as raised:
        load_scene(path)
    message = str(raised.value)
    assert "\n" not in message
    return message.removeprefix(f"{path}")


TWO_FLUIDS = """\
# two fluids
frames = 4

[[fluids]]
name = "red"
viscosity = 0.001

[[fluids]]
name = "blue"
viscosity = -1
[fluids.source]
kind = "sphere"
center = [0, 1, 0]
"""


def test_error_names_the_line_of_the_key_in_its_own_array_block(tmp_path):
    assert load_error(tmp_path, TWO_FLUIDS) == ":10: fluids[1].viscosity = -1 is out of range; must be in [0, 10000]"


def test_error_in_a_nested_table_of_the_second_block(tmp_path):
    text = TWO_FLUIDS.replace("viscosity = -1", "viscosity = 0")
    assert load_error(tmp_path, text) == (":11: fluids[1].source.radius is missing; a source of kind 'sphere' needs "
                                          "center = [x, y, z] and radius > 0")


def test_unknown_key_lists_what_is_allowed(tmp_path):
    message = load_error(tmp_path, "frames = 2\nframez = 3\n")
    assert message.startswith(":2: unknown key 'framez'; allowed: fluids, gravity, rotation, obstacles, ")
    assert message.endswith("(did you mean 'frames'?)")
    message = load_error(tmp_path, "[[fluids]]\nname = 'a'\n\n[[fluids]]\nviscocity = 1\n")
    assert message.startswith(":5: unknown key 'fluids[1].viscocity'; allowed: name, color, viscosity, ")


def test_wrong_type_says_what_is_expected(tmp_path):
    assert load_error(tmp_path, "frames = 'many'") == (
        ':1: frames = "many" has the wrong type (a string); must be a whole number between 1 and 100000')
    assert load_error(tmp_path, "gravity = [0, -9.81]") == (
        ":1: gravity = [0, -9.81] has the wrong type (an array of 2); must be an array of 3 numbers, [x, y, z], "
        "each in [-1e8, 1e8]")
    assert load_error(tmp_path, "[fluids]\nname = 'a'") == (
        ':1: fluids = {name = "a"} has the wrong type (a table); must be an array of tables ([[fluids]] blocks)')
    assert ":1: seed = true has the wrong type (true/false)" in load_error(tmp_path, "seed = true")


def test_missing_mask_image_names_the_resolved_path(tmp_path):
    message = load_error(tmp_path, "[[obstacles]]\nkind = 'mask'\nimage = 'masks/wall.png'\n")
    missing = tmp_path / "masks" / "wall.png"
    assert message == (f':3: obstacles[0].image = "masks/wall.png" names a missing file: {missing}; '
                       "check the path (a scene file's paths start at its folder)")


def test_mask_that_is_not_an_image_is_reported(tmp_path):
    (tmp_path / "notes.png").write_text("not a png")
    message = load_error(tmp_path, "[[fluids]]\n[fluids.source]\nkind = 'mask'\nimage = 'notes.png'\n")
    assert message.startswith(':4: fluids[0].source.image = "notes.png" is not an image Pillow can read')


@pytest.mark.parametrize("text,expected", [
    ("maps = [\n  'color',  # [ not a table\n  'stain',\n]\nfps = -1\n",
     ":5: fps = -1 is out of range; must be in (0, 1000]"),
    ('title = """\nframes = 1\n"""\n', ":1: unknown key 'title'"),
    ("[[fluids]]\nsource.kind = 'cone'\n", ":2: fluids[0].source.kind = \"cone\" is not allowed"),
    ("[[fluids]]\nsource = { kind = 'sphere', radius = -1 }\n", ":2: fluids[0].source.radius = -1 is out of range"),
    ("[rotation]\naxis = [0, 0, 0]\n", ":2: rotation.axis = [0, 0, 0] is not allowed; the axis must not be zero"),
    ("[[fluids]]\n[[fluids]]\n", ":2: fluids[1].name = \"fluid\" is already the name of fluids[0]"),
    ("[[obstacles]]\nkind = 'box'\nlower = [0, 0, 0]\nupper = [1, 0, 1]\n", ":4: obstacles[0].upper = [1, 0, 1] is "
     "not allowed; it must lie above lower"),
    ("[[fluids]]\nradius = 1\n", ":2: unknown key 'fluids[0].radius'"),
    ("[[fluids]]\n[fluids.source]\nradius = 1\n", ":3: fluids[0].source.radius = 1 is not used by a source of kind "
     "'top' (only by kind sphere); remove it or change kind"),
    ("maps = ['color', 'colour']", ':1: maps = ["color", "colour"] lists unknown name "colour"'),
    ("resolution = 65536", ":1: resolution = 65536 is out of range; must be between 8 and 32768"),
    ("coverage = nan", ":1: coverage = nan is out of range; must be in (0, 1]"),
    ("when = 1979-05-27", ":1: unknown key 'when'"),
    ("frames = 2\nframes = 3\n", ":2: not valid TOML (Cannot overwrite a value at column 11); fix the syntax"),
])
def test_error_line_and_message(tmp_path, text, expected):
    assert load_error(tmp_path, text).startswith(expected)


def test_numbers_too_large_or_too_deep_for_python_are_reported(tmp_path):
    assert load_error(tmp_path, "fps = 1" + "0" * 400).startswith(":1: fps = 1000000000")
    assert "not valid TOML (Exceeds the limit" in load_error(tmp_path, "fps = 1" + "0" * 5000)
    assert "nested too deeply" in load_error(tmp_path, "maps = " + "[" * 5000 + "]" * 5000)


def test_scene_file_problems_before_parsing(tmp_path):
    with pytest.raises(FlowtexError, match="scene file not found"):
        load_scene(tmp_path / "none.toml")
    with pytest.raises(FlowtexError, match="is a folder"):
        load_scene(tmp_path)
    (tmp_path / "latin1.toml").write_bytes("name = 'caf\xe9'".encode("latin-1"))
    with pytest.raises(FlowtexError, match="is not UTF-8 text"):
        load_scene(tmp_path / "latin1.toml")


def test_a_full_scene_file_loads_into_the_dataclasses(tmp_path):
    from PIL import Image

    from flowtex.scene import Fluid, Obstacle, Source

    Image.new("L", (8, 8), 255).save(tmp_path / "mask.png")
    scene = load_scene(write(tmp_path, """\
frames = 10
fps = 30
particle_count = 500
resolution = 256
maps = ["color", "flow"]
gravity = [0, 0, -9.81]
seed = 3
meters_per_unit = 0.01

[rotation]
axis = [1, 0, 0]
degrees_per_second = 45
start = 0.5

[[fluids]]
name = "paint"
color = [1, 0, 0]
viscosity = 1e-3
[fluids.source]
kind = "uv_rect"
rect = [0, 0, 0.5, 1]

[[fluids]]
name = "ink"
source = { kind = "mask", image = "mask.png" }

[[obstacles]]
kind = "box"
lower = [-1, -1, -1]
upper = [1, 1, 1]
"""))
    assert (scene.frames, scene.fps, scene.particle_count, scene.resolution, scene.seed) == (10, 30.0, 500, 256, 3)
    assert scene.maps == ("color", "flow") and scene.gravity == (0.0, 0.0, -9.81) and scene.meters_per_unit == 0.01
    assert scene.rotation == Rotation(axis=(1.0, 0.0, 0.0), degrees_per_second=45.0, start=0.5)
    assert scene.fluids[0] == Fluid(name="paint", color=(1.0, 0.0, 0.0), viscosity=1e-3,
                                    source=Source(kind="uv_rect", rect=(0.0, 0.0, 0.5, 1.0)))
    assert scene.fluids[1].source == Source(kind="mask", image=tmp_path / "mask.png")
    assert scene.obstacles == [Obstacle(kind="box", lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0))]
    assert isinstance(scene.fps, float) and isinstance(scene.frames, int)


# ---------------------------------------------------------------- scenes built in Python


@pytest.mark.parametrize("make,expected", [
    (lambda: Scene(frames=0), "scene: frames = 0 is out of range; must be between 1 and 100000"),
    (lambda: Scene(frames=2.5), "scene: frames = 2.5 has the wrong type (a number)"),
    (lambda: Scene(seed=-1), "scene: seed = -1 is out of range"),
    (lambda: Scene(gravity=(0.0, float("nan"), 0.0)), "scene: gravity = [0.0, nan, 0.0] is out of range"),
    (lambda: Scene(maps="color"), "scene: maps = \"color\" has the wrong type (a string)"),
    (lambda: Scene(fluids=[]), "scene: fluids needs at least 1 [[fluids]] block"),
    (lambda: Scene(fluids=[_fluid("a"), _fluid("b", viscosity=-1.0)]),
     "scene: fluids[1].viscosity = -1.0 is out of range; must be in [0, 10000]"),
    (lambda: Scene(fluids=[_fluid("a", source=_source(kind="sphere", radius=1.0))]),
     "scene: fluids[0].source.center is missing; a source of kind 'sphere' needs center = [x, y, z] and radius > 0"),
    (lambda: Scene(fluids=[_fluid("a", source=_source(kind="uv_rect", rect=(0.5, 0.0, 0.2, 1.0)))]),
     "scene: fluids[0].source.rect = [0.5, 0.0, 0.2, 1.0] is not allowed; must be [u0, v0, u1, v1] with u0 < u1"),
    (lambda: Scene(fluids=[_fluid("a"), _fluid("a")]),
     "scene: fluids[1].name = \"a\" is already the name of fluids[0]"),
    (lambda: Scene(fluids=[_fluid("../x")]), "scene: fluids[0].name = \"../x\" is not allowed"),
    (lambda: Scene(fluids=[_fluid("a", color=(1.0, 0.5, 2.0))]),
     "scene: fluids[0].color = [1.0, 0.5, 2.0] is out of range; each number must be in [0, 1]"),
    (lambda: Scene(rotation=Rotation(axis=(0.0, 0.0, 0.0))), "scene: rotation.axis = [0.0, 0.0, 0.0] is not allowed"),
    (lambda: Scene(fluids=[_fluid("a", source=_source(kind="mask", image="nowhere.png"))]),
     "scene: fluids[0].source.image = \"nowhere.png\" names a missing file: "),
])
def test_validate_names_the_key_of_a_scene_built_in_python(make, expected):
    with pytest.raises(FlowtexError) as raised:
        make().validate()
    assert str(raised.value).startswith(expected)


def _fluid(name, **options):
    from flowtex.scene import Fluid

    return Fluid(name=name, **options)


def _source(**options):
    from flowtex.scene import Source

    return Source(**options)


def test_numpy_numbers_are_accepted():
    Scene(frames=np.int64(3), fps=np.float32(30.0), gravity=np.array([0.0, -9.81, 0.0])).validate()


SCENE_MD = Path(__file__).parent.parent / "docs" / "SCENE.md"


def test_scene_md_documents_every_key():
    import dataclasses

    from flowtex.scene import Fluid, Obstacle, Source

    text = SCENE_MD.read_text()
    for cls in (Scene, Fluid, Source, Rotation, Obstacle):
        for f in dataclasses.fields(cls):
            assert f"| `{f.name}` |" in text, f"docs/SCENE.md does not list {cls.__name__}.{f.name}"


def test_scene_md_full_example_loads(tmp_path):
    from PIL import Image

    example = SCENE_MD.read_text().split("```toml\n")[1].split("```")[0]
    (tmp_path / "masks").mkdir()
    Image.new("L", (8, 8)).save(tmp_path / "masks" / "no_paint.png")
    scene = load_scene(write(tmp_path, example))
    assert [f.name for f in scene.fluids] == ["honey", "ink"] and len(scene.obstacles) == 2


def test_base_texture_path_is_relative_to_the_scene_file(tmp_path):
    from PIL import Image

    (tmp_path / "textures").mkdir()
    Image.new("RGB", (2, 2), "red").save(tmp_path / "textures" / "base.png")
    scene = load_scene(write(tmp_path, 'base_texture = "textures/base.png"\n'))
    assert Path(scene.base_texture) == tmp_path / "textures" / "base.png"


def test_a_base_texture_names_a_udim_set_by_its_tiles_files(tmp_path):
    from PIL import Image

    for tile in (1001, 1012):
        Image.new("RGB", (2, 2), "red").save(tmp_path / f"albedo.{tile}.png")
    scene = load_scene(write(tmp_path, 'base_texture = "albedo.<UDIM>.png"\n'))
    assert Path(scene.base_texture) == tmp_path / "albedo.<UDIM>.png"
    with pytest.raises(FlowtexError, match="base_texture = .* names a UDIM set with no tiles' files: "):
        Scene(base_texture=tmp_path / "colour.<UDIM>.png").validate()
    (tmp_path / "albedo.1002.png").write_text("not an image")
    with pytest.raises(FlowtexError, match="is not an image Pillow can read .*albedo.1002.png"):
        Scene(base_texture=tmp_path / "albedo.<UDIM>.png").validate()
    # a mask's image is one file, never a set
    with pytest.raises(FlowtexError, match="names a missing file"):
        Scene(fluids=[_fluid("a", source=_source(kind="mask", image=tmp_path / "albedo.<UDIM>.png"))]).validate()

