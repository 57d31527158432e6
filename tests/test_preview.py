import dataclasses
import json

import numpy as np
import pytest
import trimesh
from PIL import Image
from trimesh.visual.material import PBRMaterial

from flowtex.bake import bake
from flowtex.errors import FlowtexError
from flowtex.images import to_8bit
from flowtex.mesh_io import Material, load_mesh
from flowtex.preview import Renderer, render_previews, render_view
from flowtex.primitives import plane, uv_sphere
from flowtex.scene import Fluid, Scene, Source

BACKGROUND = (0.18, 0.18, 0.2)
SIZE = 96


def left_half_texture(color, size=64):
    """An RGBA texture in the bake UVs: ``color`` where u < 0.5, transparent elsewhere."""
    texture = np.zeros((size, size, 4), dtype=np.uint8)
    texture[:, : size // 2] = (*color, 255)
    return texture


def pixels(image, x_fraction, y_fraction, radius=2):
    """The pixels of a small square around a point given as fractions of the width and height, shape (n, 3)."""
    height, width = image.shape[:2]
    x, y = round(x_fraction * width), round(y_fraction * height)
    return image[y - radius : y + radius + 1, x - radius : x + radius + 1].reshape(-1, 3).astype(int)


def assert_red(values):
    assert (values[:, 0] > 150).all() and (values[:, 1:] < 60).all(), values


def assert_grey(values):
    assert (values > 150).all() and (np.ptp(values, axis=1) < 12).all(), values


def assert_background(values):
    np.testing.assert_allclose(values, np.broadcast_to(to_8bit(np.asarray(BACKGROUND)), values.shape), atol=1)


def two_boxes_glb(path):
    """A GLB with a red box at x = -1 and a blue one at x = +1, one part each."""
    scene = trimesh.Scene()
    for name, x, color in (("left", -1.0, [230, 40, 40, 255]), ("right", 1.0, [40, 60, 230, 255])):
        box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
        box.apply_translation((x, 0.0, 0.0))
        box.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(name=name, baseColorFactor=color))
        scene.add_geometry(box, geom_name=name)
    scene.export(path)
    return path


def test_dye_shows_where_the_texture_puts_it(device):
    # Seen from +Z, the upright plane's u = 0 edge is on the left of the image; at yaw 180 it is on the right.
    front = render_view(plane(), left_half_texture((255, 0, 0)), width=SIZE, height=SIZE, yaw_deg=0.0,
                        pitch_deg=0.0, background=BACKGROUND, device=device)
    back = render_view(plane(), left_half_texture((255, 0, 0)), width=SIZE, height=SIZE, yaw_deg=180.0,
                       pitch_deg=0.0, background=BACKGROUND, device=device)

    assert front.shape == (SIZE, SIZE, 3) and front.dtype == np.uint8
    assert_red(pixels(front, 0.35, 0.5))
    assert_grey(pixels(front, 0.65, 0.5))
    assert_red(pixels(back, 0.65, 0.5))
    assert_grey(pixels(back, 0.35, 0.5))
    for image in (front, back):
        assert_background(pixels(image, 0.05, 0.05))
        assert_background(pixels(image, 0.95, 0.5))


def test_preview_of_a_bake_has_the_dye_where_the_bake_put_it(tmp_path, device):
    # One frame shows the fluid where it starts: over the left half of the plane's UVs.
    paint = Fluid(name="paint", color=(0.1, 0.3, 0.9), source=Source(kind="uv_rect", rect=(0.0, 0.0, 0.5, 1.0)))
    scene = Scene(frames=1, resolution=64, particle_count=400, fluids=[paint])
    bake(plane(), scene, out_dir=tmp_path, device="cpu")
    texture = np.asarray(Image.open(tmp_path / "color.0001.png"))

    image = render_view(plane(), texture, width=SIZE, height=SIZE, yaw_deg=0.0, pitch_deg=0.0, device=device)

    dyed, clean = pixels(image, 0.3, 0.5), pixels(image, 0.7, 0.5)
    assert (dyed[:, 2] > dyed[:, 0] + 80).all(), dyed
    assert_grey(clean)


def test_dye_is_laid_over_the_assets_own_texture(device):
    green = Image.new("RGB", (4, 4), (0, 200, 0))
    mesh = plane()
    mesh = dataclasses.replace(mesh, source_face_uvs=mesh.face_uvs,
                               materials=(Material(name="grass", base_color=(1, 1, 1, 1), base_texture=green),))

    image = render_view(mesh, left_half_texture((255, 0, 0)), width=SIZE, height=SIZE, yaw_deg=0.0, pitch_deg=0.0,
                        device=device)

    assert_red(pixels(image, 0.35, 0.5))
    own = pixels(image, 0.65, 0.5)
    assert (own[:, 1] > 120).all() and (own[:, [0, 2]] < 40).all(), own


def test_mesh_without_texture_renders_its_base_colour(device):
    renderer = Renderer(uv_sphere(), device=device)
    view = renderer.cast(SIZE, SIZE, 30.0, 20.0)

    image = renderer.shade(view, None, BACKGROUND)

    for values in (view.bake_uv, view.base, view.light, view.highlight):
        assert np.isfinite(values).all()
    assert_grey(pixels(image, 0.5, 0.5))
    assert_background(pixels(image, 0.03, 0.03))


def test_every_mesh_of_a_file_is_rendered_in_its_own_material(tmp_path, device):
    mesh = load_mesh(two_boxes_glb(tmp_path / "boxes.glb"))
    assert len(mesh.part_names) == 2

    image = render_view(mesh, None, width=SIZE, height=SIZE, yaw_deg=0.0, pitch_deg=0.0, device=device)

    left, right = pixels(image, 0.3, 0.5), pixels(image, 0.7, 0.5)
    assert (left[:, 0] > left[:, 2] + 60).all(), left
    assert (right[:, 2] > right[:, 0] + 60).all(), right
    assert_background(pixels(image, 0.5, 0.5, radius=1))


def test_previews_of_a_bake_are_written(tmp_path, device):
    bake(uv_sphere(), Scene(frames=3, resolution=64, particle_count=150), out_dir=tmp_path, device="cpu")

    written = render_previews(tmp_path, mesh=uv_sphere(), size=SIZE, device=device)

    names = [path.name for path in written]
    assert names == ["preview_0.png", "preview_1.png", "preview_2.png", "preview_3.png", "preview.gif",
                     "contact_sheet.png"]
    assert all(path.parent == tmp_path and path.is_file() for path in written)
    assert not list(tmp_path.glob("*.part"))
    for path in written[:4]:
        with Image.open(path) as image:
            assert image.size == (SIZE, SIZE) and image.mode == "RGB"
    with Image.open(tmp_path / "preview.gif") as animation:
        assert animation.n_frames == 3 and animation.size == (SIZE, SIZE)
    with Image.open(tmp_path / "contact_sheet.png") as sheet:
        # three 64-texel thumbnails in a 2 x 2 grid with 4-pixel gaps
        assert sheet.size == (2 * 68 + 4, 2 * 68 + 4)


def test_previews_load_the_baked_mesh_file(tmp_path, device):
    out_dir = tmp_path / "out"
    bake(two_boxes_glb(tmp_path / "boxes.glb"), Scene(frames=2, resolution=32, particle_count=100),
         out_dir=out_dir, device="cpu")

    written = render_previews(out_dir, views=1, size=32, device=device)

    assert [path.name for path in written] == ["preview_0.png", "preview.gif", "contact_sheet.png"]


def test_previews_of_a_generated_mesh_need_the_mesh(tmp_path):
    bake(uv_sphere(), Scene(frames=1, resolution=32, particle_count=100), out_dir=tmp_path, device="cpu")

    with pytest.raises(FlowtexError, match="pass the mesh"):
        render_previews(tmp_path)
    with pytest.raises(FlowtexError, match="960 faces"):
        render_previews(tmp_path, mesh=plane())


def test_previews_need_a_bake_folder(tmp_path):
    with pytest.raises(FlowtexError, match="report.json"):
        render_previews(tmp_path, mesh=plane())


def test_a_normal_map_lights_the_surface_with_the_normals_it_holds(device):
    mesh = plane(divisions=4)
    texture = np.zeros((8, 8, 4), dtype=np.uint8)

    def render(normal):
        normal_map = None if normal is None else np.broadcast_to(
            0.5 + 0.5 * np.asarray(normal) / np.linalg.norm(normal), (8, 8, 3))
        return render_view(mesh, texture, width=SIZE, height=SIZE, yaw_deg=0.0, pitch_deg=0.0, device=device,
                           normal_map=normal_map)

    plain = render(None)
    # a flat normal map decodes to the mesh's own normal, in the baker's tangent frame
    np.testing.assert_allclose(render([0.0, 0.0, 1.0]).astype(int), plain.astype(int), atol=1)
    # the key light comes from the upper left: normals turned left catch more of it, right less
    middle = pixels(plain, 0.5, 0.5).mean()
    assert pixels(render([-0.4, 0.0, 1.0]), 0.5, 0.5).mean() > middle + 5
    assert pixels(render([0.4, 0.0, 1.0]), 0.5, 0.5).mean() < middle - 5


def test_previews_of_an_exr_bake_match_those_of_a_png_bake(tmp_path):
    pytest.importorskip("OpenEXR", reason="the OpenEXR bindings are not installed (pip install 'flowtex[exr]')")
    mesh = uv_sphere(segments=16, rings=8)
    previews = {}
    for file_format in ("png", "exr"):
        out = tmp_path / file_format
        bake(mesh, Scene(frames=2, resolution=32, particle_count=100, maps=("color",), format=file_format),
             out_dir=out, device="cpu")
        render_previews(out, mesh=mesh, views=1, size=48, device="cpu")
        previews[file_format] = np.asarray(Image.open(out / "preview_0.png")).astype(int)
    assert (tmp_path / "exr" / "color.0002.exr").is_file()
    np.testing.assert_allclose(previews["exr"], previews["png"], atol=1)


def tile_colour(rgb, size=16):
    return np.broadcast_to(np.array([*rgb, 255], np.uint8), (size, size, 4)).copy()


def test_on_udim_tiles_each_face_wears_its_own_tiles_image(tmp_path, device):
    from test_udim import write_tiled_plane

    # the plane's thirds (x in [0, 1], [1, 2], [2, 3]) lie on tiles 1001, 1002 and 1011
    mesh = load_mesh(write_tiled_plane(tmp_path / "tiles.obj"))
    assert mesh.udim.tiles == (1001, 1002, 1011)
    textures = [tile_colour((255, 0, 0)), np.zeros((16, 16, 4), np.uint8), tile_colour((0, 0, 255))]
    image = render_view(mesh, textures, width=SIZE, height=SIZE, yaw_deg=0.0, pitch_deg=90.0, device=device)
    assert_red(pixels(image, 0.22, 0.5))
    assert_grey(pixels(image, 0.5, 0.5))
    blue = pixels(image, 0.78, 0.5)
    assert (blue[:, 2] > 150).all() and (blue[:, :2] < 60).all(), blue
    with pytest.raises(ValueError, match="one per tile"):
        render_view(mesh, textures[0], width=8, height=8, device=device)


def test_previews_of_a_udim_bake_wear_every_tile_and_lay_the_tiles_out_on_the_sheet(tmp_path, device):
    from test_udim import dye_scene, write_tiled_plane

    path = write_tiled_plane(tmp_path / "tiles.obj")
    out = tmp_path / "out"
    # the paint starts on the plane's third part, whose island is on tile 1011
    bake(path, dye_scene(frames=3), out_dir=out, device="cpu")

    written = render_previews(out, views=1, size=SIZE, device=device)

    assert [p.name for p in written] == ["preview_0.png", "preview.gif", "contact_sheet.png"]
    with Image.open(out / "contact_sheet.png") as sheet:
        sheet = np.asarray(sheet.convert("RGB"))
    # each frame: tiles 1001, 1002 in the lower row and 1011 above 1001, 32 texels each, 1 pixel
    # apart; three frames in two columns of 65-pixel thumbnails, 4 pixels apart
    assert sheet.shape == (2 * (65 + 4) + 4, 2 * (65 + 4) + 4, 3)
    frame_1 = sheet[4:4 + 65, 4:4 + 65].astype(int)
    upper_left, lower_left, upper_right = frame_1[:32, :32], frame_1[33:, :32], frame_1[:32, 33:]
    red = lambda block: ((block[..., 0] > 150) & (block[..., 1] < 80)).mean()
    assert red(upper_left) > 0.1 and red(lower_left) == 0
    assert (upper_right == sheet[0, 0]).all(), "no tile 1012: the sheet's backdrop"
    # the model render shows the dye on the third part of the plane (to the right, seen from the front)
    with Image.open(out / "preview_0.png") as preview:
        preview = np.asarray(preview.convert("RGB")).astype(int)
    redness = preview[..., 0] - preview[..., 1]
    columns = np.nonzero(redness > 80)[1]
    assert len(columns) > 20 and columns.mean() > 0.6 * SIZE


def test_previews_refuse_a_mesh_on_other_tiles_than_the_bakes(tmp_path, device):
    from test_udim import dye_scene, write_tiled_plane

    path = write_tiled_plane(tmp_path / "tiles.obj")
    bake(path, dye_scene(frames=1), out_dir=tmp_path / "out", device="cpu")
    with pytest.raises(FlowtexError, match="baked on UDIM tiles 1001, 1002, 1011, but the mesh given lies on no UDIM"):
        render_previews(tmp_path / "out", mesh=load_mesh(path, udim=False), device=device)
    # a file is read on the bake's tiles
    assert len(render_previews(tmp_path / "out", mesh=path, views=1, size=16, device=device)) == 3


def test_previews_of_boxtextured_on_its_udim_tiles_match_those_of_its_atlas(tmp_path, shared_meshes):
    """BoxTextured's faces lie on tiles 1001-1006: the same scene baked on those tiles and on an
    atlas of its own (--no-udim) simulates the same fluid, so the two previews show the dye on the
    same pixels; a face wearing another tile's image, or its own turned, would move it."""
    path = shared_meshes / "BoxTextured.glb"
    redness = {}
    # the atlas packs the six faces three across, a third of it each: at three times a tile's
    # resolution a face has as many texels in both
    for udim, resolution in (("on", 64), ("off", 3 * 64)):
        out = tmp_path / udim
        bake(path, Scene(frames=3, resolution=resolution, particle_count=600, maps=("color",), udim=udim),
             out_dir=out, device="cpu")
        assert bool(json.loads((out / "report.json").read_text())["mesh"].get("udim_tiles")) == (udim == "on")
        # the views turned to the dye's side (looking down) and the one beside it
        for view in render_previews(out, views=4, size=SIZE, device="cpu")[:4]:
            image = np.asarray(Image.open(view).convert("RGB")).astype(int)
            redness[udim, view.name] = image[..., 0] - image[..., 1] > 80
    for name in ("preview_0.png", "preview_2.png", "preview_3.png"):
        on_tiles, on_atlas = redness["on", name], redness["off", name]
        assert on_atlas.sum() > 0.03 * SIZE**2, f"{name} shows the dye"
        assert (on_tiles ^ on_atlas).sum() < 0.05 * on_atlas.sum(), name
