"""Bad input stops with one line, exit code 2 and no traceback; a mesh that can still bake, bakes, with a note."""

import importlib
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from flowtex import budget
from flowtex.budget import check_memory, estimate_bake_memory, uv_covered_fraction
from flowtex.cli import main
from flowtex.errors import FlowtexError
from flowtex.scene import Fluid, Scene

FAST = ["-n", "2", "-r", "32", "-p", "60", "--device", "cpu"]
TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
# an open box without UVs: five squares, ten triangles
BOX = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
       "f 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\nf 1 4 3 2\n")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "flowtex.cli", *args], capture_output=True, text=True)


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("flowtex: error:")]


BAD_MESHES = {
    "missing file": (None, "file not found"),
    "unknown format": ("points.xyz", "0 0 0\n", "unknown mesh format '.xyz'"),
    "empty file": ("empty.obj", "", "file is empty"),
    "point cloud obj": ("cloud.obj", TRIANGLE, "a point cloud"),
    "point cloud ply": ("cloud.ply", "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                        "property float z\nend_header\n0 0 0\n1 1 1\n", "a point cloud"),
    "nan vertices": ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite coordinates"),
    "inf vertices": ("inf.off", "OFF\n3 1 0\n0 0 0\ninf 0 0\n0 1 0\n3 0 1 2\n", "NaN or infinite coordinates"),
    "huge vertices": ("stray.obj", "v 0 0 0\nv 1e30 0 0\nv 0 1 0\nf 1 2 3\n", "a vertex coordinate reaches 1e+30"),
    "no faces": ("nothing.obj", "# exported empty\n", "has no faces"),
    "only zero-area faces": ("line.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "zero area"),
    "not a mesh": ("garbage.glb", "not a glb at all", "trimesh could not read it as GLB"),
}


def bad_mesh(tmp_path, case):
    name, *content = BAD_MESHES[case]
    if name is None:
        return tmp_path / "nowhere.obj", content[0]
    content, expected = content
    path = tmp_path / name
    path.write_text(content)
    return path, expected


@pytest.mark.parametrize("case", BAD_MESHES)
def test_bad_mesh_is_one_line_exit_2_before_any_output(tmp_path, capsys, case):
    path, expected = bad_mesh(tmp_path, case)
    out = tmp_path / "out"
    assert main(["bake", str(path), "-o", str(out), *FAST, "-q"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"flowtex: error: {path}") and expected in line
    assert not out.exists(), "a mesh that cannot be read stops before the output folder is made"


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file, so chmod 000 blocks nothing")
def test_unreadable_mesh_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "locked.obj"
    path.write_text(BOX)
    path.chmod(0)
    assert main(["bake", str(path), "-o", str(tmp_path / "out"), *FAST, "-q"]) == 2
    assert "cannot be read (Permission denied)" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["nan vertices", "point cloud ply"])
def test_bad_mesh_shows_no_traceback_unless_debug(tmp_path, case):
    path, expected = bad_mesh(tmp_path, case)
    result = run_cli("bake", str(path), "-o", str(tmp_path / "out"), *FAST, "-q")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert expected in line
    debug = run_cli("bake", str(path), "-o", str(tmp_path / "out"), *FAST, "-q", "--debug")
    assert debug.returncode == 2 and "Traceback" in debug.stderr and expected in error_lines(debug.stderr)[0]


def test_bad_scene_file_is_one_line_naming_file_line_and_key(tmp_path):
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    scene = tmp_path / "scene.toml"
    scene.write_text('frames = 2\n\n[[fluids]]\nname = "a"\n\n[[fluids]]\nname = "b"\nviscosity = -1\n')
    result = run_cli("bake", str(mesh), "--scene", str(scene), "-o", str(tmp_path / "out"), *FAST, "-q")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line == f"flowtex: error: {scene}:8: fluids[1].viscosity = -1 is out of range; must be in [0, 10000]"
    assert not (tmp_path / "out").exists()


def test_missing_scene_file_exits_2(tmp_path, capsys):
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    assert main(["bake", str(mesh), "--scene", str(tmp_path / "none.toml"), *FAST, "-q"]) == 2
    assert "none.toml: scene file not found" in capsys.readouterr().err


def test_a_source_wholly_under_an_obstacle_exits_2_in_one_line(tmp_path, capsys):
    # an obstacle mask white over the whole UV square leaves the source no candidate at all
    # (it raised an IndexError from the Poisson-disk sampler)
    from PIL import Image

    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    Image.new("L", (16, 16), 255).save(tmp_path / "everywhere.png")
    scene = tmp_path / "scene.toml"
    scene.write_text('frames = 2\n\n[[obstacles]]\nkind = "mask"\nimage = "everywhere.png"\n')
    assert main(["bake", str(mesh), "--scene", str(scene), "-o", str(tmp_path / "out"), *FAST, "-q"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == ("flowtex: error: scene: fluids[0].source has no room for particles outside the obstacles; "
                    "move or enlarge it, or clear the obstacles where it pours")


def test_output_folder_blocked_by_a_file_exits_2(tmp_path, capsys):
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["bake", str(mesh), "-o", str(blocker / "out"), *FAST, "-q"]) == 2
    assert "cannot write to the output folder" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_folder_exits_2(tmp_path, capsys):
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    out = tmp_path / "locked"
    out.mkdir()
    out.chmod(0o555)
    assert main(["bake", str(mesh), "-o", str(out), *FAST, "-q"]) == 2
    assert "cannot write to the output folder" in capsys.readouterr().err


# a fluid without the default paint's adhesion: its stick-or-slide threshold turns float32 rounding,
# which differs between mesh sizes, into a different run; what this checks is the units
SIZE_SCENE = Scene(frames=3, resolution=32, particle_count=100, maps=("color", "stain", "wetness", "flow"),
                   fluids=[Fluid(name="paint", surface_tension=1.0, deposit_rate=1e-4)])


def bake_sphere(out_dir, radius: float) -> tuple[dict, dict[str, np.ndarray]]:
    """The report and every image (by file name) of SIZE_SCENE baked on a UV sphere of ``radius``."""
    from flowtex.bake import bake
    from flowtex.primitives import uv_sphere

    result = bake(uv_sphere(radius=radius), SIZE_SCENE, out_dir=out_dir, device="cpu")
    assert result.report["status"] == "finished"
    return result.report, {path.name: np.asarray(Image.open(path), dtype=np.int16) for path in result.files}


@pytest.fixture(scope="module")
def unit_sphere_bake(tmp_path_factory):
    return bake_sphere(tmp_path_factory.mktemp("unit"), 1.0)


# SPH constants such as 4 / (pi h^8) overflowed float32 for such meshes (a NaN time step) until
# the simulation ran in units of the mesh's size. By default the mesh is 1 m across whatever
# its units, so every size is the same flow and bakes the same images.
@pytest.mark.parametrize("radius", [1e-6, 1e12])
def test_mesh_of_any_size_bakes_the_images_of_the_same_mesh_at_unit_size(tmp_path, unit_sphere_bake, radius):
    unit_report, unit_images = unit_sphere_bake
    report, images = bake_sphere(tmp_path, radius)
    assert images.keys() == unit_images.keys()
    for name, image in images.items():
        # float32 rounding of other coordinates may move a texel by one level (measured: none)
        assert np.abs(image - unit_images[name]).max() <= 1, name
    # the report keeps to the mesh's units
    assert report["steps"]["steps"] == unit_report["steps"]["steps"]
    assert report["mesh"]["diagonal"] == pytest.approx(radius * unit_report["mesh"]["diagonal"])
    assert report["particles"]["smoothing_length"] == pytest.approx(radius * unit_report["particles"]["smoothing_length"])
    assert report["scene"]["meters_per_unit"] == pytest.approx(unit_report["scene"]["meters_per_unit"] / radius)


def test_mesh_scaled_by_a_power_of_two_bakes_bit_for_bit_alike(tmp_path, unit_sphere_bake):
    # the simulation's unit is a power of two of the mesh's, so rescaling by one rounds nothing
    _, images = bake_sphere(tmp_path, 2.0**-20)
    for name, image in images.items():
        np.testing.assert_array_equal(image, unit_sphere_bake[1][name], err_msg=name)


# ---------------------------------------------------------------- meshes that still bake, with a note

STILL_BAKES = {
    # three triangles on one edge, like the pages of a book
    "non-manifold": ("book.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0 -1 0\nf 1 2 3\nf 2 1 4\nf 1 2 5\n",
                     "1 edge shared by three or more faces (non-manifold)"),
    "duplicate faces": ("doubled.obj", BOX + "f 1 2 6\nf 6 5 1\n", "dropped 2 duplicate faces"),
    # two squares side by side in 3D, laid on the same UV square
    "overlapping uvs": ("stacked.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 1 0 -1\nv 1 1 -1\n"
                        "vt 0.1 0.1\nvt 0.9 0.1\nvt 0.9 0.9\nvt 0.1 0.9\n"
                        "f 1/1 2/2 3/3 4/4\nf 2/1 5/2 6/3 3/4\n",
                        "overlap (41412 texels of 256x256 claimed twice or more): triangles 0 and 1, 2 and 3"),
    # a square whose UVs are flipped left to right
    "mirrored uvs": ("mirrored.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                     "vt 0.9 0.1\nvt 0.1 0.1\nvt 0.1 0.9\nvt 0.9 0.9\nf 1/1 2/2 3/3 4/4\n",
                     "mirrored UVs on 2 faces (1 whole island)"),
}


@pytest.mark.parametrize("case", STILL_BAKES)
def test_flawed_mesh_bakes_with_a_note(tmp_path, capsys, case):
    name, content, expected = STILL_BAKES[case]
    path = tmp_path / name
    path.write_text(content)
    out = tmp_path / "out"
    assert main(["bake", str(path), "-o", str(out), *FAST]) == 0
    notes = [line.removeprefix("note: ") for line in capsys.readouterr().err.splitlines() if line.startswith("note: ")]
    assert any(expected in note for note in notes), notes
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "finished" and report["errors"]["particles_lost"] == 0
    assert any(expected in note for note in report["mesh"]["notes"])
    assert (out / "color.0002.png").is_file()


# ---------------------------------------------------------------- memory, estimated before allocating

GIB = 2**30


@pytest.fixture
def eight_gib_free(monkeypatch):
    """The host has 8 GiB free, whatever this machine has."""
    monkeypatch.setattr(budget, "host_available_memory", lambda: 8 * GIB)


def test_default_scene_fits_in_memory():
    estimate = check_memory(Scene(), face_count=10_000, device="cpu")
    assert 50 * 2**20 < sum(estimate.values()) < GIB


def test_huge_resolution_fails_fast_naming_the_texel_maps(eight_gib_free):
    start = time.perf_counter()
    with pytest.raises(FlowtexError) as raised:
        check_memory(Scene(resolution=32768), face_count=1000, device="cpu")
    assert time.perf_counter() - start < 1.0
    message = str(raised.value)
    assert message.startswith("resolution 32768 needs about ") and "GiB for the texel maps" in message
    assert "but the cpu has 8.0 GiB free; lower --resolution" in message


def test_huge_particle_count_fails_naming_the_particles(eight_gib_free):
    with pytest.raises(FlowtexError, match=r"^2000000000 particles need about \d+ GiB for the particles .*"
                                           r"lower --particles"):
        check_memory(Scene(particle_count=2_000_000_000, resolution=64), face_count=1000, device="cpu")


def test_a_gpu_is_checked_against_its_own_free_memory(eight_gib_free):
    class SmallGpu:
        is_cuda, is_cpu, alias, name, free_memory = True, False, "cuda:0", "Small GPU", 1 * GIB

    with pytest.raises(FlowtexError, match=r"but cuda:0 \(Small GPU\) has 1.0 GiB free; lower --resolution"):
        check_memory(Scene(resolution=8192), face_count=1000, device=SmallGpu())
    # the host's part of the same bake fits in 8 GiB
    check_memory(Scene(resolution=2048), face_count=1000, device=SmallGpu())


def test_estimate_grows_with_what_is_baked():
    def total(**options) -> int:
        return sum(estimate_bake_memory(Scene(**options), 1000).values())

    assert total(resolution=2048) > 3 * total(resolution=1024)
    assert total(particle_count=100_000) > total(particle_count=1000)
    assert total(maps=("color", "flow", "composite")) > total(maps=("color",))
    assert total(fluids=[Fluid(name="a"), Fluid(name="b"), Fluid(name="c")]) > total()
    assert total(solver="field", field_resolution=2048) > total(solver="field", field_resolution=256)
    half = sum(estimate_bake_memory(Scene(), 1000, covered_fraction=0.5).values())
    assert half < total()


def test_covered_fraction_of_a_half_square_layout():
    import numpy as np

    face_uvs = np.array([[[0, 0], [1, 0], [0, 1]]], dtype=float)
    assert 0.5 <= uv_covered_fraction(face_uvs) <= 0.6


@pytest.fixture
def no_large_allocations(monkeypatch, eight_gib_free):
    """Seeding and the texel map fail the test if the bake gets that far: the check must come first."""
    # the module, not the function flowtex/__init__.py exports under the same name
    bake_module = importlib.import_module("flowtex.bake")

    def allocated(*args, **kwargs):
        raise AssertionError("the bake allocated before checking its memory")

    monkeypatch.setattr(bake_module, "seed_particles", allocated)
    monkeypatch.setattr(bake_module, "build_bake_texel_map", allocated)


@pytest.mark.parametrize("option,expected", [(["-r", "32768"], "lower --resolution"),
                                             (["-p", "2000000000"], "lower --particles")])
def test_bake_too_big_for_memory_exits_2_before_allocating(tmp_path, capsys, no_large_allocations, option, expected):
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    out = tmp_path / "out"
    assert main(["bake", str(mesh), "-o", str(out), "-n", "2", "--device", "cpu", "-q", *option]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert re.match(r"flowtex: error: .* needs? about \d+ GiB for the ", line) and expected in line
    assert not out.exists()


def test_unknown_device_exits_2(tmp_path, capsys):
    mesh = tmp_path / "box.obj"
    mesh.write_text(BOX)
    assert main(["bake", str(mesh), "-o", str(tmp_path / "out"), *FAST[:-2], "--device", "gpu", "-q"]) == 2
    assert "unknown device 'gpu'" in capsys.readouterr().err
