"""The greyscale maps that steer the fluid on UDIM tiles (issues 17/18): obstacle masks,
wettability and absorbency read one image a tile (``name.<UDIM>.png``), each face its own tile's
image at its UV within the tile; a tile the set has no file for reads the map's neutral value; a
single image keeps spanning tile 1001's square."""

import re
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from PIL import Image

from flowtex.adhesion import wettability_map
from flowtex.bake import bake
from flowtex.cli import main
from flowtex.errors import FlowtexError
from flowtex.film import ABSORBED, parcel_areas, RESIDUE
from flowtex.mesh_io import load_mesh
from flowtex.obstacles import Obstacles
from flowtex.particles import seed_particles
from flowtex.scene import Fluid, Obstacle, Scene, Source
from flowtex.simulation import Simulation
from flowtex.surface import Surface
from flowtex.uv_maps import tile_notes
from flowtex.walls import _faces_obstacles_may_touch
from test_adhesion import eval_wettability
from test_udim import dye_scene, write_tiled_plane

CENTROID = np.full(3, 1.0 / 3.0)


def write_grey_set(folder: Path, stem: str, tiles: dict[int, np.ndarray]) -> Path:
    """A UDIM set ``stem.<tile>.png`` of 8-bit grey images; the set's name pattern."""
    for tile, pixels in tiles.items():
        Image.fromarray(np.asarray(pixels, np.uint8)).save(folder / f"{stem}.{tile}.png")
    return folder / f"{stem}.<UDIM>.png"


def tiled_surface(tmp_path, offsets=((0, 0), (1, 0), (0, 1)), span=0.9) -> Surface:
    """The 3 x 1 plane of test_udim, thirds on tiles 1001, 1002 and 1011 (blocks 0, 1, 2)."""
    return Surface.from_mesh(load_mesh(write_tiled_plane(tmp_path / "tiles.obj", offsets=offsets, span=span)),
                             device="cpu")


def test_each_face_reads_its_own_tiles_wettability_and_a_tile_without_a_file_is_fully_wettable(tmp_path):
    # tiles of different sizes; tile 1011 has no file
    pattern = write_grey_set(tmp_path, "wax", {1001: np.full((8, 8), 51), 1002: np.full((4, 16), 204)})
    surface = tiled_surface(tmp_path)
    scene = Scene(fluids=[Fluid(name="drop", adhesion=4.0)], wettability=pattern)
    scene.validate()
    wettability, lowest = wettability_map(surface, scene)
    assert lowest == pytest.approx(0.2)
    faces = surface.stats.face_count
    w = wp.zeros(faces, dtype=float, device="cpu")
    difference = wp.zeros(faces, dtype=wp.vec3, device="cpu")
    wp.launch(eval_wettability, dim=faces,
              inputs=[surface.arrays, wettability, wp.array(np.arange(faces, dtype=np.int32), dtype=wp.int32),
                      wp.array(np.tile(CENTROID, (faces, 1)), dtype=wp.vec3), 0.05, w, difference], device="cpu")
    expected = np.array([51 / 255, 204 / 255, 1.0])[surface.udim.face_block]
    np.testing.assert_allclose(w.numpy(), expected, rtol=1e-6)
    # each tile's map is uniform: no drive anywhere, its edge included
    assert np.abs(difference.numpy()).max() < 1e-6
    assert tile_notes(scene, surface.udim) == ["wettability wax.<UDIM>.png has no file for tile 1011: read there "
                                               "as 1 (fully wettable)"]


def test_the_film_soaks_in_only_on_the_tile_whose_absorbency_is_white_and_the_balance_closes(tmp_path):
    """A 2 x 1 plane whose halves fill tiles 1001 and 1002, fluid resting over both (gravity
    along the normal); the set has porous.1002.png, white, and no file for 1001 (sealed). Each
    parcel on tile 1002 soaks in r A per second of the run, those on 1001 nothing, and residue +
    absorbed + carried = poured to round-off."""
    pattern = write_grey_set(tmp_path, "porous", {1002: np.full((8, 8), 255)})
    surface = tiled_surface(tmp_path, offsets=((0, 0), (1, 0)), span=1.0)
    scene = Scene(fluids=[Fluid(name="glaze", source=Source(kind="uv_rect", rect=(0.05, 0.05, 1.95, 0.95)))],
                  particle_count=200, fps=24.0, resolution=32, absorbency=pattern, absorption_rate=1e-4)
    scene.validate()
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    for frame in (2, 3):
        simulation.advance_frame(frame)
    absorbed = simulation.state.texel_film.numpy()[:, ABSORBED].reshape(2, 32, 32)  # blocks: 1001, 1002
    assert absorbed[0].sum() == 0.0 and absorbed[1].sum() > 0.0
    balance = simulation.film.volume_balance(simulation.state)
    assert balance["relative_error"] < 1e-12 and balance["absorbed_m3"] == pytest.approx(absorbed[1].sum(), rel=1e-12)
    # per parcel, away from the tiles' shared edge (u = 1), which none crosses in two frames
    face = simulation.state.particle_face.numpy()
    u = np.einsum("nk,nk->n", simulation.state.particle_bary.numpy(), surface.host_face_uvs[face, :, 0])
    loss = simulation.film.parcel_volume[0] - simulation.state.particle_volume.numpy()
    elapsed = float(simulation.state.film_clock.numpy()[0])
    assert (u < 0.8).sum() > 20 and (u > 1.2).sum() > 20
    assert (loss[u < 0.8] == 0.0).all()
    np.testing.assert_allclose(loss[u > 1.2], scene.absorption_rate * parcel_areas(particles)[0] * elapsed, rtol=1e-9)


def test_paint_over_boxtextureds_tiles_soaks_in_only_on_the_tiles_whose_absorbency_has_a_file(shared_meshes, tmp_path):
    """BoxTextured's sides are tiles 1001..1006; the set has white files for 1001..1003 alone.
    Paint poured over a top edge runs over several sides: where it runs on 1004..1006 (residue
    there) nothing soaks in, and the balance holds."""
    pattern = write_grey_set(tmp_path, "porous", {tile: np.full((16, 16), 255) for tile in (1001, 1002, 1003)})
    mesh = load_mesh(shared_meshes / "BoxTextured.glb")
    scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, drying_time=1.2,
                                source=Source(kind="sphere", center=(0.5, 0.5, 0.0), radius=0.45))],
                  particle_count=800, fps=12.0, resolution=64, absorbency=pattern, absorption_rate=2e-3)
    assert tile_notes(scene, mesh.udim) == ["absorbency porous.<UDIM>.png has no file for tiles 1004, 1005, 1006: "
                                            "read there as 0 (sealed)"]
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    for frame in range(2, 17):
        simulation.advance_frame(frame)
    texels = simulation.state.texel_film.numpy().reshape(6, 64 * 64, -1).sum(axis=1)  # blocks: 1001..1006
    assert texels[0, ABSORBED] > 0.0
    assert (texels[3:, RESIDUE] > 0.0).sum() >= 2 and (texels[3:, ABSORBED] == 0.0).all()
    assert simulation.film.volume_balance(simulation.state)["relative_error"] < 1e-12


def test_an_obstacle_mask_set_blocks_only_on_its_tiles_white(tmp_path):
    # tile 1001's image black (of another size), 1002's white, 1011 without a file
    pattern = write_grey_set(tmp_path, "tape", {1001: np.zeros((4, 4)), 1002: np.full((8, 8), 255)})
    surface = tiled_surface(tmp_path)
    obstacles = [Obstacle(kind="mask", image=pattern)]
    solids = Obstacles.build(surface, obstacles)
    faces = np.arange(surface.stats.face_count)
    centroids = surface.host_points[surface.host_faces].mean(axis=1)
    inside = solids.inside(faces, np.tile(CENTROID, (len(faces), 1)), centroids)
    np.testing.assert_array_equal(inside, surface.udim.face_block == 1)
    # the walls' outline search looks on tile 1002's faces alone
    assert set(surface.udim.face_block[_faces_obstacles_may_touch(surface, obstacles)]) == {1}
    # fluid poured over every tile starts on 1001 and 1011 alone, and gravity towards 1002 (+x)
    # runs none onto it in two frames (without the mask a few cross from 1001 by then)
    scene = Scene(fluids=[Fluid(source=Source(kind="uv_rect", rect=(0.0, 0.0, 2.0, 2.0)))], obstacles=obstacles,
                  particle_count=150, gravity=(9.81, 0.0, 0.0))
    particles, state = seed_particles(surface, scene)
    assert set(surface.udim.face_block[state.particle_face.numpy()]) == {0, 2}
    simulation = Simulation(surface, particles, state, scene)
    for frame in (2, 3):
        simulation.advance_frame(frame)
    assert 1 not in surface.udim.face_block[simulation.state.particle_face.numpy()]


def test_a_single_mask_image_on_tiles_spans_tile_1001_and_other_tiles_read_its_nearest_edge(tmp_path):
    # white on the right half (u > 0.5): tile 1001 blocks by u, tile 1002 (to its right) reads the
    # white last column everywhere, tile 1011 (above) reads the top row, split by u as 1001 is
    image = tmp_path / "half.png"
    Image.fromarray(np.repeat([[0] * 4 + [255] * 4], 8, axis=0).astype(np.uint8)).save(image)
    surface = tiled_surface(tmp_path)
    solids = Obstacles.build(surface, [Obstacle(kind="mask", image=image)])
    faces = np.arange(surface.stats.face_count)
    inside = solids.inside(faces, np.tile(CENTROID, (len(faces), 1)),
                           surface.host_points[surface.host_faces].mean(axis=1))
    u_in_tile = surface.udim.tile_uvs(surface.host_face_uvs)[:, :, 0].mean(axis=1)
    block = surface.udim.face_block
    np.testing.assert_array_equal(inside, np.where(block == 1, True, u_in_tile > 0.5))
    note, = tile_notes(Scene(obstacles=[Obstacle(kind="mask", image=image)]), surface.udim)
    assert note.startswith("the obstacles[0].image image spans the UV square of tile 1001 alone") and \
        "half.<UDIM>.png" in note


@pytest.mark.parametrize("key", ["absorbency", "wettability", "obstacles"])
def test_a_map_set_of_no_files_is_refused_as_a_base_texture_set_is(tmp_path, key):
    missing = tmp_path / "porous.<UDIM>.png"
    fluids = [Fluid(name="drop", adhesion=4.0)]
    scene = Scene(fluids=fluids, obstacles=[Obstacle(kind="mask", image=missing)]) if key == "obstacles" else \
        Scene(fluids=fluids, **{key: missing})
    with pytest.raises(FlowtexError, match=r"\.image = .* names a UDIM set with no tiles' files: " if key == "obstacles"
                       else f"^scene: {key} = .* names a UDIM set with no tiles' files: "):
        scene.validate()


def test_the_command_line_refuses_a_map_set_of_no_files_in_one_line_exit_2(tmp_path, capsys):
    mesh = write_tiled_plane(tmp_path / "tiles.obj")
    (tmp_path / "scene.toml").write_text('absorbency = "porous.<UDIM>.png"\n')
    assert main(["bake", str(mesh), "--scene", str(tmp_path / "scene.toml"), "-o", str(tmp_path / "out"), "-q",
                 "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "absorbency = " in err[0] and "names a UDIM set with no tiles' files" in err[0]


def test_a_map_set_with_no_file_on_the_meshs_tiles_is_refused_before_the_bake(tmp_path):
    # painted for tiles 1005 and 1006; the plane lies on 1001, 1002 and 1011
    pattern = write_grey_set(tmp_path, "porous", {1005: np.full((4, 4), 255), 1006: np.full((4, 4), 255)})
    message = "^" + re.escape(f"{pattern}: none of its tiles' files lies on the mesh's UDIM tiles (1001, 1002, 1011); "
                              "name the set painted for this mesh's UVs") + "$"
    with pytest.raises(FlowtexError, match=message):
        bake(write_tiled_plane(tmp_path / "tiles.obj"), dye_scene(absorbency=pattern), out_dir=tmp_path / "out",
             device="cpu")
    assert not (tmp_path / "out").exists()


def test_a_scene_file_names_its_map_sets_relative_to_itself(tmp_path):
    from flowtex.scene_file import load_scene

    (tmp_path / "masks").mkdir()
    for stem in ("tape", "wax", "porous"):
        write_grey_set(tmp_path / "masks", stem, {1002: np.full((4, 4), 255)})
    (tmp_path / "scene.toml").write_text(
        'wettability = "masks/wax.<UDIM>.png"\nabsorbency = "masks/porous.<UDIM>.png"\n'
        '[[fluids]]\nadhesion = 5.0\n[[obstacles]]\nkind = "mask"\nimage = "masks/tape.<UDIM>.png"\n')
    scene = load_scene(tmp_path / "scene.toml")
    assert (scene.wettability, scene.absorbency, scene.obstacles[0].image) == tuple(
        tmp_path / "masks" / f"{stem}.<UDIM>.png" for stem in ("wax", "porous", "tape"))
