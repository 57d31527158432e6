"""UDIM tiles: UVs on several unit squares bake one image per map, tile and frame."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flowtex.bake import bake
from flowtex.budget import estimate_bake_memory
from flowtex.errors import FlowtexError
from flowtex.mesh_io import load_mesh
from flowtex.particles import seed_particles
from flowtex.scene import Fluid, Scene, Source
from flowtex.solvers.field import SolverField
from flowtex.surface import Surface
from flowtex.texels import build_bake_texel_map, build_texel_map, texel_surface_area
from flowtex.udim import udim_layout

TILE_OFFSETS = {1001: (0, 0), 1002: (1, 0), 1011: (0, 1)}


def write_tiled_plane(path: Path, offsets=tuple(TILE_OFFSETS.values()), cells: int = 4, span: float = 0.9) -> Path:
    """A horizontal 3 x 1 plane (y = 0) whose thirds, x in [k, k + 1], are UV islands of ``span``
    placed at ``offsets`` (tile corners); faces of one third share its island."""
    lines, faces, first = [], [], 1
    for part, (tile_u, tile_v) in enumerate(offsets):
        for j in range(cells + 1):
            for i in range(cells + 1):
                lines.append(f"v {part + i / cells} 0 {j / cells}")
                margin = (1.0 - span) / 2
                lines.append(f"vt {tile_u + margin + span * i / cells} {tile_v + margin + span * j / cells}")
        for j in range(cells):
            for i in range(cells):
                a = first + j * (cells + 1) + i
                b, c, d = a + 1, a + cells + 2, a + cells + 1
                faces += [f"f {a}/{a} {c}/{c} {b}/{b}", f"f {a}/{a} {d}/{d} {c}/{c}"]
        first += (cells + 1) ** 2
    path.write_text("\n".join(lines + faces) + "\n")
    return path


def dye_scene(**overrides) -> Scene:
    """Paint starting on the third part of the plane (x in [2, 3]), whose island is on tile 1011."""
    values = dict(frames=2, resolution=32, particle_count=120, maps=("color", "mask"),
                  fluids=[Fluid(name="paint", source=Source(kind="sphere", center=(2.5, 0.0, 0.5), radius=0.3))])
    values.update(overrides)
    return Scene(**values)


def test_tiles_are_numbered_1001_plus_u_plus_ten_v_and_stack_into_the_unit_square():
    # one triangle on each of tiles 1011, 1001 and 1002
    origin = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 0.0]])
    triangle = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]])
    layout, why_not = udim_layout(origin[:, None, :] + triangle)
    assert why_not == "" and layout.tiles == (1001, 1002, 1011)
    assert layout.face_block.tolist() == [2, 0, 1]
    stacked = layout.stacked_uvs(origin[:, None, :] + triangle)
    # block k holds the k-th tile, from the top: v in [1 - (k + 1) / 3, 1 - k / 3]
    np.testing.assert_allclose(stacked[1], np.c_[triangle[:, 0], (2 + triangle[:, 1]) / 3])
    np.testing.assert_allclose(stacked[0], np.c_[triangle[:, 0], triangle[:, 1] / 3])
    image = np.arange(6 * 2).reshape(6, 2)
    assert [(tile, part.tolist()) for tile, part in layout.split(image)] == [
        (1001, [[0, 1], [2, 3]]), (1002, [[4, 5], [6, 7]]), (1011, [[8, 9], [10, 11]])]


def test_a_face_over_a_tile_edge_or_outside_the_ten_columns_is_no_udim_layout():
    layout, why_not = udim_layout(np.array([[[0.5, 0.5], [1.5, 0.5], [0.5, 0.9]]]))
    assert layout is None and "reach over a tile edge" in why_not
    layout, why_not = udim_layout(np.array([[[-0.9, 0.1], [-0.1, 0.1], [-0.5, 0.9]]]))
    assert layout is None and "no UDIM tile" in why_not


def test_islands_on_three_tiles_keep_the_files_uvs(tmp_path):
    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj"))
    assert not mesh.uvs_generated and mesh.udim.tiles == (1001, 1002, 1011)
    assert mesh.face_uvs.max() > 1.5
    (note,) = mesh.notes
    assert "3 UDIM tiles (1001, 1002, 1011)" in note


def test_no_udim_gives_the_atlas_and_udim_names_a_unit_square_tile_1001(tmp_path):
    tiled = write_tiled_plane(tmp_path / "tiles.obj")
    mesh = load_mesh(tiled, udim=False)
    assert mesh.uvs_generated and mesh.udim is None and "outside [0, 1]" in mesh.notes[0]
    unit = load_mesh(write_tiled_plane(tmp_path / "unit.obj", offsets=[(0, 0)]), udim=True)
    assert not unit.uvs_generated and unit.udim.tiles == (1001,)
    assert load_mesh(tmp_path / "unit.obj").udim is None


@pytest.mark.parametrize("offsets, span, why", [
    ([(0, 0), (1, 0), (1, 0)], 0.9, "overlap on a tile"),  # two islands on tile 1002
    ([(0, 0), (1, 0), (2, 0)], 1.5, "reach over a tile edge"),  # islands spanning tiles repeat
])
def test_overlapping_or_repeating_uvs_still_get_the_atlas_with_a_note(tmp_path, offsets, span, why):
    mesh = load_mesh(write_tiled_plane(tmp_path / "m.obj", offsets=offsets, span=span))
    assert mesh.uvs_generated and mesh.udim is None
    (note,) = mesh.notes
    assert "not UDIM tiles" in note and why in note and "unwrapped with xatlas" in note


def test_padding_stays_within_its_tile():
    # a triangle along the bottom edge of tile 0 (block 0 of 2): its padding must not reach block 1
    triangle = np.array([[[0.2, 0.5], [0.8, 0.5], [0.5, 0.75]]])
    texel_map = build_texel_map(triangle, 16, 32, padding=8, tiles=2, device="cpu")
    source = texel_map.pad_source.reshape(32, 16)
    assert (source[:16] >= 0).any() and (source[16:] == -1).all()
    untiled = build_texel_map(triangle, 16, 32, padding=8, device="cpu")
    assert (untiled.pad_source.reshape(32, 16)[16:] >= 0).any(), "the test's island is near enough to bleed"


def test_three_tiles_bake_an_image_per_map_tile_and_frame_with_the_dye_on_its_islands_tile(tmp_path):
    mesh = write_tiled_plane(tmp_path / "tiles.obj")
    result = bake(mesh, dye_scene(), out_dir=tmp_path / "out", device="cpu")
    names = sorted(p.name for p in (tmp_path / "out").glob("*.png"))
    assert names == sorted(f"{stem}.{frame:04d}.{tile}.png" for stem in ("color", "mask_paint")
                           for tile in (1001, 1002, 1011) for frame in (1, 2))
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["mesh"]["udim_tiles"] == [1001, 1002, 1011]
    assert sorted(report["files"]) == names
    assert report["maps"]["color"]["files"] == "color.####.<UDIM>.png"
    for tile in (1001, 1002, 1011):
        color = np.asarray(Image.open(tmp_path / "out" / f"color.0002.{tile}.png"))
        assert color.shape == (32, 32, 4)
        painted = color[..., 3] > 0
        # the paint starts on the island of tile 1011, a centred disc of it, and nowhere else
        assert painted.any() == (tile == 1011)
    color = np.asarray(Image.open(tmp_path / "out" / "color.0002.1011.png"))
    rows, cols = np.nonzero(color[..., 3] > 0)
    assert abs(rows.mean() - 15.5) < 3 and abs(cols.mean() - 15.5) < 3
    assert result.report["maps"]["mask"]["files"] == "mask_<fluid>.####.<UDIM>.png"


def test_the_usd_stage_names_udim_tiles_and_validates(tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdShade

    from test_usd_export import _validation_errors

    result = bake(write_tiled_plane(tmp_path / "tiles.obj"), dye_scene(maps=("color",)), out_dir=tmp_path / "out",
                  device="cpu", usd=True)
    assert _validation_errors(result.stage) == []
    stage = Usd.Stage.Open(str(result.stage))
    files = [UsdShade.Shader(prim).GetInput("file") for prim in stage.Traverse()
             if prim.GetTypeName() == "Shader" and UsdShade.Shader(prim).GetInput("file")]
    assert files
    # the stage shows the composite, which a USD bake adds
    assert sorted(file.Get(Usd.TimeCode(2)).path for file in files) == ["./color.0002.<UDIM>.png",
                                                                        "./composite.0002.<UDIM>.png"]


def test_the_field_solver_takes_its_own_atlas_on_udim_uvs(tmp_path):
    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj"))
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, _ = seed_particles(surface, Scene(particle_count=50))
    assert SolverField(surface, particles, resolution=32, check_interval=0).parameterisation == "atlas"


def test_the_memory_estimate_counts_every_tile():
    scene = Scene(resolution=512, maps=("color", "stain"))
    one, three = estimate_bake_memory(scene, 100), estimate_bake_memory(scene, 100, tiles=3)
    for group in ("texel_map", "frame_images", "images"):
        assert three[group] == 3 * one[group]
    assert three["particle_state"] == one["particle_state"]


@pytest.mark.parametrize("resolution", [4096, 8192])
def test_large_tiles_are_estimated_as_all_tiles_together_and_refused_up_front(monkeypatch, resolution):
    # the tiles stack into one texel map and one frame buffer, so a tiled bake holds every tile at once
    from flowtex import budget
    from flowtex.errors import FlowtexError

    scene = Scene(resolution=resolution, maps=("color", "stain", "wetness", "normal", "height"))
    one = sum(estimate_bake_memory(scene, 1000).values())
    six = sum(estimate_bake_memory(scene, 1000, tiles=6).values())
    particles = estimate_bake_memory(scene, 1000)["particle_state"]
    assert six - particles == pytest.approx(6 * (one - particles), rel=0.01)
    monkeypatch.setattr(budget, "host_available_memory", lambda: 2 * one)
    budget.check_memory(scene, 1000, "cpu", tiles=1)
    with pytest.raises(FlowtexError, match=rf"^resolution {resolution} on 6 UDIM tiles needs about .* lower --resolution"):
        budget.check_memory(scene, 1000, "cpu", tiles=6)
    # more texels than int32 numbers: refused before any estimate, whatever the memory
    monkeypatch.setattr(budget, "host_available_memory", lambda: 2**60)
    too_many = 2**31 // resolution**2 + 1
    with pytest.raises(FlowtexError, match=rf"^resolution {resolution} on {too_many} UDIM tiles is .* lower --resolution to"):
        budget.check_memory(scene, 1000, "cpu", tiles=too_many)


def test_udim_options_set_the_scene():
    from flowtex.cli import build_parser, scene_from_args

    for flags, mode in (([], "auto"), (["--udim"], "on"), (["--no-udim"], "off")):
        assert scene_from_args(build_parser().parse_args(["bake", "m.obj", *flags])).udim == mode


def test_texels_of_all_tiles_add_up_to_the_surface_area(tmp_path):
    # each tile is one unit of UV area; conservative border texels add 1.4% at 128 texels a tile
    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj"))
    surface = Surface.from_mesh(mesh, device="cpu")
    area = texel_surface_area(build_bake_texel_map(mesh, 128, device="cpu"), mesh.face_uvs, surface.host_face_area)
    assert area.sum() / surface.host_face_area.sum() == pytest.approx(1.0, abs=0.03)


def test_a_single_mask_or_absorbency_image_on_udim_tiles_is_noted(tmp_path):
    mask = tmp_path / "mask.png"
    Image.fromarray(np.full((8, 8), 255, np.uint8)).save(mask)
    scene = dye_scene(frames=1, fluids=[Fluid(name="paint", source=Source(kind="mask", image=mask))], absorbency=mask)
    said = []
    bake(write_tiled_plane(tmp_path / "tiles.obj"), scene, out_dir=tmp_path / "out", device="cpu", notes=said.append)
    assert any("a mask source's image spans the UV square of tile 1001 alone" in note for note in said)
    assert any("the absorbency image spans the UV square of tile 1001 alone" in note and "mask.<UDIM>.png" in note
               for note in said)


def test_uvs_at_one_point_beyond_tile_1001_are_no_tiles(tmp_path):
    # every corner at (3.5, 0.5), on tile 1004: no area, so the atlas and the no-area note
    path = write_tiled_plane(tmp_path / "point.obj", offsets=[(3, 0)], span=0.0)
    mesh = load_mesh(path)
    assert mesh.uvs_generated and mesh.udim is None and "span no area" in mesh.notes[0]


def write_tile_textures(folder: Path, tops_and_bottoms: dict) -> Path:
    """A UDIM set ``albedo.<tile>.png``: per tile, its top half (v > 0.5) one colour and its bottom
    half another; the set's name pattern."""
    for tile, (top, bottom) in tops_and_bottoms.items():
        pixels = np.empty((8, 8, 3), np.uint8)
        pixels[:4], pixels[4:] = top, bottom
        Image.fromarray(pixels).save(folder / f"albedo.{tile}.png")
    return folder / "albedo.<UDIM>.png"


def name_in_mtl(obj: Path, texture: str) -> Path:
    """``obj`` given an MTL beside it whose one material has ``map_Kd texture``."""
    obj.with_suffix(".mtl").write_text(f"newmtl painted\nKd 1 1 1\nmap_Kd {texture}\n")
    obj.write_text(f"mtllib {obj.with_suffix('.mtl').name}\nusemtl painted\n" + obj.read_text())
    return obj


@pytest.mark.parametrize("named_in", ["scene", "mtl"])
def test_a_udim_base_texture_set_gives_each_tiles_composite_its_own_tiles_image(tmp_path, named_in):
    # tile 1011, where the paint starts, is not in the set: its faces keep the white material
    halves = {1001: ((200, 30, 30), (30, 200, 30)), 1002: ((30, 30, 200), (220, 220, 40))}
    base = write_tile_textures(tmp_path, halves)
    mesh = write_tiled_plane(tmp_path / "tiles.obj")
    if named_in == "mtl":
        mesh, base = name_in_mtl(mesh, base.name), None
    bake(mesh, dye_scene(frames=1, maps=("composite",), base_texture=base), out_dir=tmp_path / "out", device="cpu")
    for tile, (top, bottom) in halves.items():
        composite = np.asarray(Image.open(tmp_path / "out" / f"composite.0001.{tile}.png")).astype(int)
        # rows 8 and 24 of 32: v = 0.73 and 0.23, inside the island (0.05..0.95) and a half each
        np.testing.assert_allclose(composite[8, 4:28, :3], np.broadcast_to(top, (24, 3)), atol=1)
        np.testing.assert_allclose(composite[24, 4:28, :3], np.broadcast_to(bottom, (24, 3)), atol=1)
    composite = np.asarray(Image.open(tmp_path / "out" / "composite.0001.1011.png")).astype(int)
    assert (composite[4, 4:28, :3] == 255).all(), "away from the paint, the white material"
    assert (composite[..., 0] - composite[..., 1] > 100).any(), "the paint over it"


def test_previews_show_each_face_its_tiles_base_texture(tmp_path):
    from flowtex.mesh_io import with_base_texture
    from flowtex.preview import render_view

    base = write_tile_textures(tmp_path, {1001: ((200, 30, 30),) * 2, 1002: ((30, 30, 200),) * 2})
    mesh = with_base_texture(load_mesh(write_tiled_plane(tmp_path / "tiles.obj")), base)
    image = render_view(mesh, None, width=96, height=96, yaw_deg=0.0, pitch_deg=90.0, device="cpu").astype(int)
    # seen from above, the plane's thirds from left to right: tiles 1001, 1002 and 1011 (white)
    thirds = [image[40:56, x - 4:x + 4].reshape(-1, 3) for x in (21, 48, 75)]
    assert (thirds[0][:, 0] > thirds[0][:, 2] + 80).all() and (thirds[1][:, 2] > thirds[1][:, 0] + 80).all()
    assert (np.ptp(thirds[2], axis=1) < 12).all() and (thirds[2] > 150).all()


def test_a_udim_base_texture_set_of_no_files_is_refused(tmp_path):
    from flowtex.mesh_io import with_base_texture

    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj"))
    # one line, the same whoever names the set
    message = "^" + re.escape(f"{tmp_path / 'colour.<UDIM>.png'}: no UDIM tiles of that name (colour.1001.png, ...); "
                              "check the name and folder") + "$"
    with pytest.raises(FlowtexError, match=message):
        with_base_texture(mesh, tmp_path / "colour.<UDIM>.png")
    with pytest.raises(FlowtexError, match=message):
        load_mesh(name_in_mtl(write_tiled_plane(tmp_path / "named.obj"), "colour.<UDIM>.png"))
