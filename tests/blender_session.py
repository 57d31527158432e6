"""The Blender side of tests/test_blender_addon.py, run by it in a subprocess (bpy loads once per
process and brings its own USD, which must not meet usd-core's in the test process).

    python3 tests/blender_session.py ADDON_ZIP WORK_DIR [USD_STAGE]

Installs the add-on zip as Blender's "Install from Disk" does, bakes a vertical plane through the
panel's operator (a tiny bake on the CPU), imports it, renders frames 1 and N with Cycles, imports
a flowtex USD stage when given one, and writes WORK_DIR/session.json with what it found.
"""

import json
import math
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import bpy

ADDON_ZIP, WORK = Path(sys.argv[1]), Path(sys.argv[2])
USD_STAGE = Path(sys.argv[3]) if len(sys.argv) > 3 else None
FRAMES, FPS, RENDER_SIZE = 8, 30, 64
facts = {}

bpy.ops.extensions.package_install_files(filepath=str(ADDON_ZIP), repo="user_default", enable_on_install=True)
module_name = next(name for name in bpy.context.preferences.addons.keys() if name.endswith(".flowtex"))
addon = sys.modules[module_name]
facts["addon"] = module_name
bpy.context.preferences.addons[module_name].preferences.python = sys.executable

scene = bpy.context.scene
for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)

# A plane standing up, facing -Y: 8x8 quads refined by a Simple subdivision the bake must apply,
# moved and turned so the world transform matters.
bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=1.0, location=(0.3, 0.0, 0.2),
                                rotation=(math.pi / 2, 0.0, 0.0), calc_uvs=True)
plane = bpy.context.active_object
plane.name = "Plane"
subdivision = plane.modifiers.new("Subdivision", "SUBSURF")
subdivision.subdivision_type = "SIMPLE"
subdivision.levels = subdivision.render_levels = 2
material = bpy.data.materials.new("Paint base")
material.use_nodes = True
material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.8, 0.8, 1.0)
material.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.7
plane.data.materials.append(material)

settings = scene.flowtex
settings.particles, settings.resolution, settings.frames, settings.device = 300, 64, FRAMES, "cpu"
bpy.ops.flowtex.fluid_add()
settings.output_dir = str(WORK / "bakes")
scene.render.fps, scene.render.fps_base = FPS, 1.0

# no flowtex in this Python: the bake stops with the message naming the fix
bpy.context.preferences.addons[module_name].preferences.python = str(WORK / "no-such-python")
try:
    bpy.ops.flowtex.bake()
except RuntimeError as error:
    facts["missing_python_error"] = str(error)
bpy.context.preferences.addons[module_name].preferences.python = sys.executable



class Recorder:
    """A layout that notes what a panel's draw() puts in it: ("prop", name), ("operator", idname)..."""

    def __init__(self, drawn):
        self.drawn = drawn

    def row(self, align=False):
        return self

    column = row

    def box(self):
        return self

    def label(self, text="", icon="NONE"):
        self.drawn.append(["label", text])

    def prop(self, data, name, text=None, **_):
        self.drawn.append(["prop", name])

    def operator(self, idname, text=None, icon="NONE"):
        self.drawn.append(["operator", idname])
        return SimpleNamespace()

    def progress(self, factor=0.0, type="BAR", text=""):
        self.drawn.append(["progress", text])

    def separator(self):
        pass


def draw_panel():
    drawn = []
    addon.panel.VIEW3D_PT_flowtex.draw(SimpleNamespace(layout=Recorder(drawn)), bpy.context)
    return drawn


facts["panel_idle"] = draw_panel()
started = time.perf_counter()
bpy.ops.flowtex.bake()
facts["panel_baking"] = draw_panel()
facts["timer_registered"] = bpy.app.timers.is_registered(addon.operators.tick)
progress = []
# headless, no event loop runs Blender's timers: turn the add-on's timer by hand
while addon.operators.job is not None:
    process = addon.operators.job.process
    progress.append(process.frames_done)
    addon.operators.tick()
    time.sleep(0.1)
facts["bake_seconds"] = time.perf_counter() - started
facts["status"] = addon.operators.status
facts["progress_seen"] = sorted(set(progress))

out_dir = WORK / "bakes" / "Plane"
facts["out_dir"] = str(out_dir)
obj_lines = (out_dir / "Plane.obj").read_text().splitlines()
points = [tuple(map(float, line.split()[1:])) for line in obj_lines if line.startswith("v ")]
facts["obj_faces"] = sum(1 for line in obj_lines if line.startswith("f "))
facts["obj_z_range"] = [min(p[2] for p in points), max(p[2] for p in points)]
facts["obj_y_range"] = [min(p[1] for p in points), max(p[1] for p in points)]


def describe(material):
    nodes = {}
    for node in material.node_tree.nodes:
        entry = {"type": node.bl_idname, "parent": node.parent.name if node.parent else None,
                 "links_out": sorted(f"{link.to_node.name}:{link.to_socket.identifier}"
                                     for output in node.outputs for link in output.links)}
        if node.bl_idname == "ShaderNodeTexImage" and node.image is not None:
            entry.update(file=Path(node.image.filepath).name, source=node.image.source,
                         colorspace=node.image.colorspace_settings.name,
                         frame_duration=node.image_user.frame_duration, frame_start=node.image_user.frame_start,
                         frame_offset=node.image_user.frame_offset, auto_refresh=node.image_user.use_auto_refresh)
        nodes[node.name] = entry
    return nodes


facts["nodes"] = describe(material)
facts["scene_fps"] = scene.render.fps / scene.render.fps_base
facts["frame_range"] = [scene.frame_start, scene.frame_end]

# importing again (the folder, at another fps) replaces the nodes instead of stacking them
scene.render.fps = 24
bpy.ops.flowtex.import_bake(directory=str(out_dir))
facts["nodes_reimported"] = describe(material)
facts["scene_fps_reimported"] = scene.render.fps / scene.render.fps_base

# frames 1 and N, face on: the orthographic camera sees exactly the plane, u to the right, v up
camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
scene.collection.objects.link(camera)
camera.location, camera.rotation_euler = (0.3, -3.0, 0.2), (math.pi / 2, 0.0, 0.0)
camera.data.type, camera.data.ortho_scale = "ORTHO", 1.0
scene.camera = camera
world = bpy.data.worlds.new("World")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
scene.world = world
scene.render.engine = "CYCLES"
scene.cycles.device, scene.cycles.samples, scene.cycles.use_denoising = "CPU", 8, False
scene.render.resolution_x = scene.render.resolution_y = RENDER_SIZE
scene.render.resolution_percentage = 100
scene.render.image_settings.file_format = "PNG"
renders = {}
for frame in (1, FRAMES):
    scene.frame_set(frame)
    scene.render.filepath = str(WORK / f"render_{frame}.png")
    bpy.ops.render.render(write_still=True)
    renders[frame] = scene.render.filepath
facts["renders"] = renders

# a long bake, cancelled from the panel once it has frames: those frames are imported
settings.frames, settings.output_dir = 2000, str(WORK / "cancelled")
bpy.ops.flowtex.bake()
while addon.operators.job is not None:
    if addon.operators.job.process.frames_done >= 3 and not addon.operators.job.process.cancelled:
        bpy.ops.flowtex.cancel()
    addon.operators.tick()
    time.sleep(0.05)
facts["cancel_status"] = addon.operators.status
facts["cancel_frame_range"] = [scene.frame_start, scene.frame_end]
facts["cancel_color_frames"] = material.node_tree.nodes["flowtex color"].image_user.frame_duration

if USD_STAGE is not None:
    before = set(bpy.data.materials)
    bpy.ops.flowtex.import_usd(filepath=str(USD_STAGE))
    facts["usd_nodes"] = {m.name: describe(m) for m in bpy.data.materials if m not in before}
    facts["usd_fps"] = scene.render.fps / scene.render.fps_base
    facts["usd_frame_range"] = [scene.frame_start, scene.frame_end]

# height, normal, roughness and thickness maps (the wetness images stand in for them) are wired
# in where files exist; the report states the height's scale
extra = WORK / "extra_maps"
extra.mkdir()
for source in out_dir.glob("*.png"):
    shutil.copy(source, extra / source.name)
    if source.name.startswith("wetness."):
        for stem in ("height", "normal", "roughness", "thickness"):
            shutil.copy(source, extra / source.name.replace("wetness", stem))
report = json.loads((out_dir / "report.json").read_text())
report["maps"]["height"] = {"files": "height.####.png", "height_scale_m": 0.002}
report["scene"]["meters_per_unit"] = 0.5
(extra / "report.json").write_text(json.dumps(report))
bpy.ops.mesh.primitive_plane_add(size=1.0, location=(5.0, 0.0, 0.0))
bpy.ops.flowtex.import_bake(directory=str(extra))
extra_material = bpy.context.active_object.active_material
facts["extra_nodes"] = describe(extra_material)
displacement = extra_material.node_tree.nodes["flowtex displacement"]
facts["displacement"] = {"scale": displacement.inputs["Scale"].default_value,
                         "midlevel": displacement.inputs["Midlevel"].default_value, "space": displacement.space,
                         "method": extra_material.displacement_method}
bpy.ops.flowtex.import_bake(directory=str(extra))
facts["extra_nodes_reimported"] = describe(extra_material)


def tiled_image_facts(material):
    found = {}
    for node in material.node_tree.nodes:
        if node.bl_idname == "ShaderNodeTexImage" and node.image is not None:
            found[node.name] = {"source": node.image.source, "file": Path(node.image.filepath).name,
                                "tiles": sorted(tile.number for tile in node.image.tiles),
                                "colorspace": node.image.colorspace_settings.name, "alpha": node.image.alpha_mode}
    return found


# a bake on UDIM tiles written as EXR (the test bakes it): tiled images stepping with the frame
udim = WORK / "udim"
if udim.is_dir():
    bpy.ops.object.select_all(action="DESELECT")
    bpy.ops.wm.obj_import(filepath=str(WORK / "tiles.obj"))
    tiled = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = tiled
    scene.frame_set(1)
    bpy.ops.flowtex.import_bake(directory=str(udim))
    tiled_material = tiled.active_material
    facts["udim_nodes"] = describe(tiled_material)
    facts["udim_images"] = {1: tiled_image_facts(tiled_material)}
    facts["udim_frame_range"] = [scene.frame_start, scene.frame_end]
    # the plane's thirds from above, orthographic: x in [0, 3], Blender y = -OBJ z in [-1, 0]
    camera.location, camera.rotation_euler = (1.5, -0.5, 3.0), (0.0, 0.0, 0.0)
    camera.data.ortho_scale = 3.0
    scene.render.resolution_x, scene.render.resolution_y = 3 * 32, 32
    for obj in scene.objects:
        obj.hide_render = obj not in (tiled, camera)
    udim_renders = {}
    for frame in (1, scene.frame_end, scene.frame_end + 3):
        scene.frame_set(frame)
        facts["udim_images"][frame] = tiled_image_facts(tiled_material)
        scene.render.filepath = str(WORK / f"udim_render_{frame}.png")
        bpy.ops.render.render(write_still=True)
        udim_renders[frame] = scene.render.filepath
    facts["udim_renders"] = udim_renders
    scene.frame_set(0)
    facts["udim_images"][0] = tiled_image_facts(tiled_material)
    facts["udim_lock_interface"] = scene.render.use_lock_interface
    # the same object baked through the panel: its own UVs on tiles, the bake's images on them
    settings.frames, settings.output_dir = 2, str(WORK / "udim_addon")
    bpy.ops.flowtex.bake()
    while addon.operators.job is not None:
        addon.operators.tick()
        time.sleep(0.05)
    facts["udim_addon_status"] = addon.operators.status
    facts["udim_addon_images"] = tiled_image_facts(tiled.active_material)
    # saved and opened again, the images still step with the frame
    blend, tiled_name = WORK / "udim.blend", tiled.name
    facts["udim_saved_frame"] = scene.frame_current
    facts["udim_saved"] = tiled_image_facts(tiled.active_material)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    bpy.context.scene.frame_set(2)
    facts["udim_reopened_frame_2"] = tiled_image_facts(bpy.data.objects[tiled_name].active_material)
    # a folder baked again at the same scene frame, on other tiles each time (from the EXR bake's
    # files): the import finds its tiled images and gives them the report's tiles, even where an
    # earlier bake's tile 1001 files are left over
    tiled = bpy.data.objects[tiled_name]
    bpy.ops.object.select_all(action="DESELECT")
    tiled.select_set(True)
    bpy.context.view_layer.objects.active = tiled
    bpy.context.scene.frame_set(1)
    retiled, udim_report = WORK / "retiled", json.loads((udim / "report.json").read_text())
    retiled.mkdir()
    facts["retiled_tiles"] = []
    for tiles in ([1001], [1001, 1002], [1002, 1011]):
        for tile in tiles:
            for source in udim.glob(f"*.{tile}.exr"):
                shutil.copy(source, retiled / source.name)
        udim_report["mesh"]["udim_tiles"] = tiles
        (retiled / "report.json").write_text(json.dumps(udim_report))
        bpy.ops.flowtex.import_bake(directory=str(retiled))
        facts["retiled_tiles"].append(tiled_image_facts(tiled.active_material)["flowtex color"]["tiles"])

(WORK / "session.json").write_text(json.dumps(facts, indent=1))
