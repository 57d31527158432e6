"""The Blender add-on (blender/flowtex_blender): its engine side on its own, then, with the bpy
package (``pip install '.[blender]'``), the add-on installed from its zip in a headless Blender,
baking a plane, importing it and a USD stage, and rendering frames 1 and N."""

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flowtex.bake import bake
from flowtex.mesh_io import write_obj
from flowtex.primitives import uv_sphere

ROOT = Path(__file__).resolve().parents[1]
SESSION = Path(__file__).with_name("blender_session.py")
FRAMES = 8  # blender_session.py's
UDIM_FRAMES = 3
UDIM_FPS = 8.0  # slow enough for the paint to slide a third of its island a frame


def load_script(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


engine = load_script("flowtex_blender_engine", ROOT / "blender" / "flowtex_blender" / "engine.py")
build = load_script("flowtex_blender_build", ROOT / "blender" / "build.py")


def flowtex_env() -> dict:
    """This worktree's flowtex first on the path, for the processes the tests start."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


# --- the engine side, no bpy ---

def test_bake_arguments_pass_the_panel_and_leave_a_scene_file_its_fluids_and_gravity(tmp_path):
    settings = engine.BakeSettings(resolution=64, frames=3, fps=30.0, particles=200, fluid_colors=["#cc1a1a"],
                                   gravity=(0.0, 0.0, -9.81), maps=("color", "wetness"), device="cpu")
    args = engine.bake_arguments(tmp_path / "m.obj", tmp_path / "out", settings)
    assert args[:2] == ["bake", str(tmp_path / "m.obj")]
    for option, value in [("--fluids", "#cc1a1a"), ("--gravity", "0,0,-9.81"), ("--fps", "30"),
                          ("--maps", "color,wetness"), ("--progress", "json"), ("--device", "cpu")]:
        assert args[args.index(option) + 1] == value

    settings.scene_file = str(tmp_path / "scene.toml")
    args = engine.bake_arguments(tmp_path / "m.obj", tmp_path / "out", settings)
    assert "--fluids" not in args and "--gravity" not in args
    assert args[args.index("--scene") + 1] == settings.scene_file


def test_hex_color_is_the_srgb_colour_in_hex():
    assert engine.hex_color((0.8, 0.1, 0.1)) == "#cc1a1a"
    assert engine.hex_color((1.2, -0.1, 0.5)) == "#ff0080"


def test_a_python_without_flowtex_and_a_missing_one_say_how_to_fix_it(tmp_path):
    with pytest.raises(engine.EngineError, match="no such Python"):
        engine.engine_command(str(tmp_path / "python9"))
    # -I -S: no PYTHONPATH, no site-packages, so no flowtex
    bare = tmp_path / "bare-python"
    bare.write_text(f'#!/bin/sh\nexec "{sys.executable}" -I -S "$@"\n')
    bare.chmod(0o755)
    with pytest.raises(engine.EngineError, match=r"has no flowtex: run '.*-m pip install flowtex'"):
        engine.engine_command(str(bare))
    assert engine.engine_command(sys.executable) == [sys.executable, "-m", "flowtex.cli"]


def test_bake_folder_counts_each_sequence_up_to_its_first_gap(tmp_path):
    image = Image.new("L", (4, 4))
    for stem, frames in {"color": (1, 2, 3), "mask_red": (1, 2, 4), "wetness": (2, 3)}.items():
        for frame in frames:
            image.save(tmp_path / f"{stem}.{frame:04d}.png")
    (tmp_path / "report.json").write_text(json.dumps({"status": "interrupted", "scene": {"fps": 29.97}}))
    bake = engine.BakeFolder.read(tmp_path)
    assert bake.sequences == {"color": 3, "mask_red": 2}
    assert bake.frames == 2 and bake.fps == 29.97 and bake.status == "interrupted"
    assert bake.is_color("color") and not bake.is_color("mask_red")
    with pytest.raises(engine.EngineError, match="no bake images"):
        engine.BakeFolder.read(tmp_path / "missing")


def test_a_tiled_bake_folder_counts_a_frame_where_every_tile_of_it_is_there(tmp_path):
    image = Image.new("L", (4, 4))
    for frame, tiles in {1: (1001, 1002), 2: (1001, 1002), 3: (1001,)}.items():
        for tile in tiles:
            image.save(tmp_path / f"color.{frame:04d}.{tile}.png")
    for frame in (1, 2):
        (tmp_path / f"height.{frame:04d}.1001.exr").write_bytes(b"")  # only the names count here
    bake = engine.BakeFolder.read(tmp_path)
    # color's frame 3 and every height frame lack tile 1002
    assert bake.tiles == (1001, 1002) and bake.sequences == {"color": 2}
    assert bake.file_name("color", "####", "<UDIM>") == "color.####.<UDIM>.png"
    # the report's tiles stand over the files'
    report = {"mesh": {"udim_tiles": [1001]}, "maps": {"height": {"height_scale_m": 0.002}},
              "scene": {"meters_per_unit": 0.5}}
    (tmp_path / "report.json").write_text(json.dumps(report))
    bake = engine.BakeFolder.read(tmp_path)
    assert bake.tiles == (1001,) and bake.sequences == {"color": 3, "height": 2}
    assert bake.extensions == {"color": "png", "height": "exr"}
    assert bake.file_name("height", 2) == "height.0002.1001.exr"
    assert bake.height_displacement_scale == pytest.approx(0.004), "2 mm in units of 0.5 m"


def test_stage_fps_reads_time_codes_per_second():
    assert engine.stage_fps('#usda 1.0\n(\n    timeCodesPerSecond = 29.97\n    upAxis = "Y"\n)\n') == 29.97
    assert engine.stage_fps("#usda 1.0\n") is None


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT cancels on POSIX only")
def test_cancelling_a_bake_keeps_its_finished_frames(tmp_path):
    mesh = tmp_path / "sphere.obj"
    write_obj(uv_sphere(), mesh)
    settings = engine.BakeSettings(resolution=32, frames=400, particles=150, maps=("color",), device="cpu",
                                   gravity=None)
    out = tmp_path / "out"
    process = engine.BakeProcess([sys.executable, "-m", "flowtex.cli"] + engine.bake_arguments(mesh, out, settings),
                                 env=flowtex_env())
    deadline = time.monotonic() + 120
    while process.poll() is None and process.frames_done < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.frames_done >= 3 and process.frames == 400, process.messages
    process.cancel()
    while (code := process.poll()) is None:
        time.sleep(0.05)
    assert code == 130 and "finished frames and report.json are kept" in process.messages[-1]
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "interrupted" and 3 <= report["frames_written"] < 400
    assert engine.BakeFolder.read(out).frames == report["frames_written"]


def test_the_zip_has_the_manifest_at_its_root_and_bad_manifests_are_refused(tmp_path):
    import tomllib
    import zipfile

    path = build.build(tmp_path)
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
    assert {"__init__.py", "blender_manifest.toml", "engine.py"} <= names
    assert not any("__pycache__" in name for name in names)
    assert path.name == f"{manifest['id']}-{manifest['version']}.zip" and manifest["type"] == "add-on"
    with pytest.raises(ValueError, match="tagline"):
        build.check_manifest({**manifest, "tagline": "x" * 65})
    with pytest.raises(ValueError, match="'license' is missing"):
        build.check_manifest({k: v for k, v in manifest.items() if k != "license"})


# --- in Blender (bpy) ---

@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One headless Blender session (blender_session.py) over the whole module: bpy loads once
    per process, and takes seconds to."""
    pytest.importorskip("bpy", reason="the Blender tests need bpy: pip install '.[blender]'")
    work = tmp_path_factory.mktemp("blender")
    zip_path = build.build(work / "dist")
    stage_args = []
    if importlib.util.find_spec("pxr") is not None:
        mesh = work / "sphere.obj"
        write_obj(uv_sphere(), mesh)
        subprocess.run([sys.executable, "-m", "flowtex.cli", "bake", str(mesh), "-o", str(work / "usd"), "-r", "64",
                        "-n", "5", "--fps", "30", "-p", "200", "--device", "cpu", "--maps", "color,wetness,mask",
                        "--usdz", "-q"], check=True, env=flowtex_env())
        stage_args = [str(work / "usd" / "flowtex.usdz")]
    # a bake on UDIM tiles 1001, 1002 and 1011, as EXR, for the session to import onto the same OBJ;
    # gravity along the plane (-z) slides the paint down its island, so every frame's files differ
    from test_udim import dye_scene, write_tiled_plane

    tiled_mesh = write_tiled_plane(work / "tiles.obj")
    bake(tiled_mesh, dye_scene(frames=UDIM_FRAMES, fps=UDIM_FPS, gravity=(0.0, 0.0, -9.81), maps=("color", "height"),
                               format="exr"), out_dir=work / "udim", device="cpu")
    # a user folder of its own, so installing the add-on leaves the real one alone
    env = {**flowtex_env(), "BLENDER_USER_RESOURCES": str(work / "blender_user")}
    result = subprocess.run([sys.executable, str(SESSION), str(zip_path), str(work), *stage_args],
                            capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    facts = json.loads((work / "session.json").read_text())
    facts["work"] = work
    return facts


def test_the_addon_installs_from_its_zip_and_names_a_missing_python(session):
    assert session["addon"] == "bl_ext.user_default.flowtex"
    assert "no-such-python: no such Python" in session["missing_python_error"]


def test_the_panel_shows_the_settings_and_bake_or_its_progress(session):
    idle, baking = session["panel_idle"], session["panel_baking"]
    assert idle[0] == ["label", "Plane"], "the active object first"
    props = [name for kind, name in idle if kind == "prop"]
    assert props == ["color", "particles", "resolution", "frames", "device", "maps", "scene_file", "real_size",
                     "output_dir"]
    assert ["operator", "flowtex.bake"] in idle and ["operator", "flowtex.cancel"] not in idle
    assert ["operator", "flowtex.cancel"] in baking and ["operator", "flowtex.bake"] not in baking
    (progress,) = [text for kind, text in baking if kind == "progress"]
    assert progress.startswith("frame 0 / "), progress
    for drawn in (idle, baking):
        assert ["operator", "flowtex.import_bake"] in drawn and ["operator", "flowtex.import_usd"] in drawn


def test_the_bake_exports_the_evaluated_mesh_in_world_space(session):
    # 8 x 8 quads, a Simple subdivision of level 2 applied: 8 * 8 * 16 quads, 2 triangles each
    assert session["obj_faces"] == 8 * 8 * 16 * 2
    # the plane stands up (turned 90 degrees about X) and was moved up by 0.2
    assert session["obj_z_range"] == pytest.approx([-0.3, 0.7], abs=1e-5)
    assert session["obj_y_range"] == pytest.approx([0.0, 0.0], abs=1e-5)


def test_the_bake_reports_progress_and_imports_when_done(session):
    assert session["timer_registered"], "a Blender timer follows the bake"
    assert session["status"].startswith(f"imported {FRAMES} frames of color, mask_fluid1, stain, wetness")
    assert max(session["progress_seen"]) <= FRAMES
    report = json.loads((Path(session["out_dir"]) / "report.json").read_text())
    assert report["status"] == "finished" and report["scene"]["gravity"] == [0.0, 0.0, pytest.approx(-9.81)]
    assert report["particles"]["fluids"][0]["name"] == "fluid1"
    red = np.asarray(Image.open(Path(session["out_dir"]) / "color.0001.png").convert("RGBA"))
    covered = red[red[..., 3] > 200]
    assert len(covered) and np.allclose(covered[:, :3].mean(axis=0), (204, 26, 26), atol=3), "the panel's red"


def image_nodes(nodes):
    return {name: node for name, node in nodes.items() if node["type"] == "ShaderNodeTexImage"}


def test_cancelling_from_the_panel_imports_the_finished_frames(session):
    status = session["cancel_status"]
    assert status.startswith("cancelled; kept and imported"), status
    kept = int(status.split()[4])
    report = json.loads((Path(session["work"]) / "cancelled" / "Plane" / "report.json").read_text())
    assert report["status"] == "interrupted" and kept == report["frames_written"] >= 3
    assert session["cancel_frame_range"] == [1, kept] and session["cancel_color_frames"] == kept


def test_every_map_is_an_image_sequence_of_the_bakes_frames(session):
    textures = image_nodes(session["nodes"])
    assert {n["file"] for n in textures.values()} == {
        "color.0001.png", "stain.0001.png", "wetness.0001.png", "mask_fluid1.0001.png"}
    for node in textures.values():
        assert node["source"] == "SEQUENCE" and node["auto_refresh"]
        assert (node["frame_duration"], node["frame_start"], node["frame_offset"]) == (FRAMES, 1, 0)
        expected = "sRGB" if node["file"].split(".")[0] in ("color", "stain") else "Non-Color"
        assert node["colorspace"] == expected, node["file"]


def test_colour_goes_over_the_base_by_its_alpha_and_wetness_into_roughness(session):
    nodes = session["nodes"]
    assert sorted(nodes["flowtex color"]["links_out"]) == [
        "flowtex colour over base:B_Color", "flowtex colour over base:Factor_Float"]
    assert nodes["flowtex colour over base"]["links_out"] == ["Principled BSDF:Base Color"]
    assert nodes["flowtex wetness"]["links_out"] == ["flowtex wet roughness:Factor_Float"]
    assert nodes["flowtex wet roughness"]["links_out"] == ["Principled BSDF:Roughness"]
    assert nodes["flowtex mask_fluid1"]["parent"] == nodes["flowtex stain"]["parent"] == "flowtex maps"


def test_importing_again_replaces_the_nodes(session):
    assert session["nodes_reimported"] == session["nodes"]


def test_the_scene_takes_the_bakes_fps_and_frames(session):
    assert session["scene_fps"] == 30.0 and session["frame_range"] == [1, FRAMES]
    # set to 24 before importing the folder again: the bake's 30 comes back
    assert session["scene_fps_reimported"] == 30.0


def test_height_normal_and_roughness_maps_are_wired_where_they_exist(session):
    nodes = session["extra_nodes"]
    assert nodes["flowtex height"]["links_out"] == ["flowtex displacement:Height"]
    assert nodes["flowtex displacement"]["links_out"] == ["Material Output:Displacement"]
    assert nodes["flowtex normal"]["links_out"] == ["flowtex normal map:Color"]
    assert nodes["flowtex normal map"]["links_out"] == ["Principled BSDF:Normal"]
    assert nodes["flowtex roughness"]["links_out"] == ["Principled BSDF:Roughness"]
    assert "flowtex wet roughness" not in nodes, "a baked roughness map replaces the wetness mix"
    assert nodes["flowtex thickness"]["parent"] == "flowtex maps"
    assert all(n["colorspace"] == "Non-Color" for name, n in image_nodes(nodes).items()
               if name.split()[-1] in ("height", "normal", "roughness", "thickness"))
    assert session["extra_nodes_reimported"] == nodes


def test_the_height_displaces_by_its_scale_in_the_meshs_units(session):
    # the session's report: height 1 is 2 mm, the mesh 0.5 m a unit, so 0.004 units; a normal
    # map already shades the relief, so the material displaces without bump
    assert session["displacement"] == {"scale": pytest.approx(0.002 / 0.5), "midlevel": 0.0, "space": "WORLD",
                                       "method": "DISPLACEMENT"}


def test_a_udim_exr_bake_imports_as_tiled_images_that_step_with_the_frame(session):
    images = session["udim_images"]
    tiles = [1001, 1002, 1011]
    for frame, shown in ((0, 1), (1, 1), (UDIM_FRAMES, UDIM_FRAMES), (UDIM_FRAMES + 3, UDIM_FRAMES)):
        assert images[str(frame)] == {
            "flowtex color": {"source": "TILED", "file": f"color.{shown:04d}.<UDIM>.exr", "tiles": tiles,
                              "colorspace": "Linear Rec.709", "alpha": "CHANNEL_PACKED"},
            "flowtex height": {"source": "TILED", "file": f"height.{shown:04d}.<UDIM>.exr", "tiles": tiles,
                               "colorspace": "Non-Color", "alpha": "CHANNEL_PACKED"}}, frame
    assert session["udim_frame_range"] == [1, UDIM_FRAMES]
    assert session["udim_lock_interface"], "the handler swaps images while a render runs"


def test_a_saved_file_with_a_udim_bake_plays_on_once_opened_again(session):
    # saved at frame 0, opened again and set to frame 2: the images keep their sequences (the
    # panel's bake, imported last, with its default maps) and the handler stays
    saved, reopened = session["udim_saved"], session["udim_reopened_frame_2"]
    assert session["udim_saved_frame"] == 0
    maps = ["color", "mask_fluid1", "stain", "wetness"]
    assert {name: image["file"] for name, image in saved.items()} == {
        f"flowtex {stem}": f"{stem}.0001.<UDIM>.png" for stem in maps}
    assert {name: image["file"] for name, image in reopened.items()} == {
        f"flowtex {stem}": f"{stem}.0002.<UDIM>.png" for stem in maps}
    nodes = session["udim_nodes"]
    assert nodes["flowtex height"]["links_out"] == ["flowtex displacement:Height"]
    assert sorted(nodes["flowtex color"]["links_out"]) == [
        "flowtex colour over base:B_Color", "flowtex colour over base:Factor_Float"]


def test_importing_a_folder_baked_again_on_other_tiles_gives_its_images_those_tiles(session):
    # the same scene frame each time, so only the import can tell the images of their new tiles
    assert session["retiled_tiles"] == [[1001], [1001, 1002], [1002, 1011]]


def test_an_object_with_uvs_on_tiles_bakes_through_the_panel_onto_its_own_tiles(session):
    status = session["udim_addon_status"]
    assert status.startswith("imported 2 frames of color"), status
    color = session["udim_addon_images"]["flowtex color"]
    assert (color["source"], color["tiles"]) == ("TILED", [1001, 1002, 1011])
    assert color["file"] == "color.0001.<UDIM>.png", "the scene at frame 1 after the bake's import"


def test_a_render_of_the_udim_bake_shows_each_tiles_image_on_its_own_island(session):
    """The camera sees the 3 x 1 plane from above: its thirds, on tiles 1001, 1002 and 1011, in
    the render's thirds; the paint starts on the third one's and slides towards OBJ z = 0, the
    render's top row (Blender y = -OBJ z, the camera's up +y), as the frames' files hold it."""
    renders = {int(frame): np.asarray(Image.open(path).convert("RGB"), dtype=float)
               for frame, path in session["udim_renders"].items()}
    rows = np.arange(renders[1].shape[0])
    width = renders[1].shape[1] // 3
    paint_row = {}
    for frame, render in renders.items():
        redness = np.clip(render[..., 0] - render[..., 1], 0.0, None)
        thirds = [redness[:, k * width:(k + 1) * width] for k in range(3)]
        assert thirds[2].mean() > 20, f"frame {frame}: tile 1011's paint on the third part"
        assert thirds[0].max() < 5 and thirds[1].max() < 5, f"frame {frame}: tiles 1001 and 1002 are bare"
        paint_row[frame] = (thirds[2].sum(axis=1) * rows).sum() / thirds[2].sum()
    # the images step with the frame (the paint's centre rises a few rows), and past the bake's
    # end the last frame's stay
    assert paint_row[1] - paint_row[UDIM_FRAMES] > 4, paint_row
    assert np.array_equal(renders[UDIM_FRAMES + 3], renders[UDIM_FRAMES])


def test_renders_of_frames_1_and_n_change_where_the_dye_moved(session):
    """The camera sees the plane face on, so render pixel (x, y) shows texel (x, y) of the maps."""
    renders = [np.asarray(Image.open(session["renders"][str(f)]).convert("RGB"), dtype=float) for f in (1, FRAMES)]
    out = Path(session["out_dir"])
    alpha = [np.asarray(Image.open(out / f"color.{f:04d}.png").convert("RGBA"), dtype=float)[..., 3] / 255
             for f in (1, FRAMES)]
    assert renders[0].shape[:2] == alpha[0].shape
    change = np.abs(renders[1] - renders[0]).mean(axis=2)
    moved = np.abs(alpha[1] - alpha[0]) > 0.5
    bare = (alpha[0] < 0.02) & (alpha[1] < 0.02)
    assert moved.sum() > 50 and bare.sum() > 50
    assert change[moved].mean() > 40, "the dye's move shows in the render"
    assert change[bare].mean() < 3, "the bare surface renders the same at both frames"
    # red where the dye covers the plane at frame 1 (a glossy red: the wet film mirrors the white sky),
    # grey where it does not
    redness = renders[0][..., 0] - renders[0][..., 1]
    assert redness[alpha[0] > 0.98].mean() > 50
    assert np.abs(redness[bare]).mean() < 5


def test_a_flowtex_usdz_imports_playing_with_the_bakes_fps(session):
    if "usd_nodes" not in session:
        pytest.skip("usd-core is not installed: no stage to import")
    (nodes,) = session["usd_nodes"].values()
    textures = image_nodes(nodes)
    composite = next(n for n in textures.values() if n["file"] == "composite.0001.png")
    # Blender's importer made this node (frame 1); the add-on turns it into the sequence in place
    assert composite["source"] == "SEQUENCE" and composite["frame_duration"] == 5
    assert composite["links_out"] == ["Principled BSDF:Base Color"]
    assert "flowtex colour over base" not in nodes, "the composite already holds the dye"
    assert {"color.0001.png", "wetness.0001.png", "mask_paint.0001.png"} <= {n["file"] for n in textures.values()}
    assert nodes["flowtex wet roughness"]["links_out"] == ["Principled BSDF:Roughness"]
    assert session["usd_fps"] == 30.0 and session["usd_frame_range"] == [1, 5]
