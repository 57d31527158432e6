"""Bake, cancel and import: the add-on's operators, and the background bake they drive.

A bake runs as a background process (``engine.BakeProcess``); a ``bpy.app.timers`` function polls
it four times a second, so Blender's UI stays live, shows its progress in the panel, and once it
ends imports what it wrote onto the object, the finished frames of a cancelled bake included.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import bpy

from .engine import BakeFolder, BakeProcess, BakeSettings, EngineError, bake_arguments, engine_command, hex_color
from .material import import_bake
from .mesh_export import ExportError, baked_uv_map, write_evaluated_obj
from .properties import PALETTE
from .usd_stage import import_stage

POLL_SECONDS = 0.25


@dataclass
class BakeJob:
    """The bake in progress (one at a time) and what its end imports onto."""

    process: BakeProcess
    object_name: str
    out_dir: Path
    uv_map: str


job: BakeJob | None = None
status = ""
"""The last bake's outcome, shown in the panel."""


def preferences(context):
    return context.preferences.addons[__package__].preferences


def bake_folder_for(context, obj) -> Path:
    """``<output>/<object name>``, the output folder made absolute against the .blend file.

    Raises:
        EngineError: The output folder is relative ('//') and the .blend file is not saved.
    """
    output = context.scene.flowtex.output_dir
    if output.startswith("//") and not bpy.data.filepath:
        raise EngineError("save the .blend file first, or set an absolute Output folder in the flowtex panel")
    safe_name = re.sub(r"[^A-Za-z0-9_.-]+", "_", obj.name)
    return Path(bpy.path.abspath(output)) / safe_name


def settings_from(context) -> BakeSettings:
    props = context.scene.flowtex
    render = context.scene.render
    return BakeSettings(
        resolution=props.resolution, frames=props.frames, fps=render.fps / render.fps_base,
        particles=props.particles, fluid_colors=[hex_color(f.color) for f in props.fluids],
        # the mesh goes out in world axes, so the scene's gravity is the bake's
        gravity=tuple(context.scene.gravity), maps=tuple(sorted(props.maps)),
        device="" if props.device == "AUTO" else props.device,
        scene_file=bpy.path.abspath(props.scene_file) if props.scene_file else "",
        meters_per_unit=context.scene.unit_settings.scale_length if props.real_size else None)


def start_bake(context) -> BakeJob:
    """Exports the active object, starts its bake and the timer that follows it.

    Raises:
        EngineError, ExportError: No mesh, no UVs, no flowtex, no output folder; the message says
            what to do.
    """
    global job, status
    if job is not None:
        raise EngineError("a bake is running; cancel it or wait for it to finish")
    obj = context.active_object
    if obj is None or obj.type != "MESH":
        raise ExportError("select a mesh object to bake")
    command = engine_command(bpy.path.abspath(preferences(context).python))
    uv_map = baked_uv_map(obj)
    out_dir = bake_folder_for(context, obj)
    mesh_path = out_dir / f"{out_dir.name}.obj"
    try:
        write_evaluated_obj(obj, context.evaluated_depsgraph_get(), mesh_path, uv_map)
    except OSError as error:
        raise EngineError(f"{out_dir}: cannot write the mesh there ({error.strerror}); "
                          "choose another Output folder") from None
    process = BakeProcess(command + bake_arguments(mesh_path, out_dir, settings_from(context)))
    job = BakeJob(process=process, object_name=obj.name, out_dir=out_dir, uv_map=uv_map)
    status = f"baking {obj.name}..."
    bpy.app.timers.register(tick, first_interval=POLL_SECONDS)
    return job


def tick() -> float | None:
    """The timer: reads the bake's progress; once it has ended, imports it. Returns the seconds
    to the next call, or None to stop."""
    global job, status
    if job is None:
        return None
    code = job.process.poll()
    _redraw()
    if code is None:
        return POLL_SECONDS
    finished, job = job, None
    status = finish_bake(finished, code)
    print(f"flowtex: {status}")
    _redraw()
    return None


def finish_bake(finished: BakeJob, code: int) -> str:
    """Imports a bake that finished, or the frames a cancelled one kept; returns what happened."""
    if code != 0 and not finished.process.cancelled:
        return f"bake failed: {finished.process.error_message()}"
    obj = bpy.data.objects.get(finished.object_name)
    try:
        bake = BakeFolder.read(finished.out_dir)
    except EngineError:
        return "cancelled before the first frame; nothing to import"
    if bake.uvs_generated:
        return (f"flowtex made its own UVs (the object's were missing, overlapped or repeated over UV tile edges), "
                f"so the maps fit {finished.out_dir / 'mesh.obj'}, not {finished.object_name}; unwrap it with each "
                "face inside one UV tile (0-1, or UDIM tiles) and bake again")
    if obj is None:
        return f"{finished.object_name} is gone; the bake is in {finished.out_dir}"
    obj["flowtex_uv_map"] = finished.uv_map
    obj["flowtex_bake"] = str(finished.out_dir)
    import_bake(bake, [obj], bpy.context.scene)
    kept = "cancelled; kept and imported" if code != 0 else "imported"
    return f"{kept} {bake.frames} frames of {', '.join(bake.sequences)} from {finished.out_dir}"


def _redraw() -> None:
    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def run_reported(operator, action) -> set[str]:
    """Runs an operator's ``action``, which returns a line saying what it did; a failure the
    add-on foresees (its message says what to do) is reported as an error, not a traceback."""
    try:
        done = action()
    except (EngineError, ExportError, OSError) as error:
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    operator.report({"INFO"}, done)
    return {"FINISHED"}


class FLOWTEX_OT_bake(bpy.types.Operator):
    """Bake fluids over the active object with flowtex, in the background, then import the maps"""

    bl_idname = "flowtex.bake"
    bl_label = "Bake"

    @classmethod
    def poll(cls, context):
        return job is None and context.active_object is not None and context.active_object.type == "MESH"

    def execute(self, context):
        return run_reported(self, lambda: f"baking {start_bake(context).object_name}")


class FLOWTEX_OT_cancel(bpy.types.Operator):
    """Stop the bake: the frames it finished are kept and imported"""

    bl_idname = "flowtex.cancel"
    bl_label = "Cancel Bake"

    @classmethod
    def poll(cls, context):
        return job is not None

    def execute(self, context):
        job.process.cancel()
        return {"FINISHED"}


class FLOWTEX_OT_import_bake(bpy.types.Operator):
    """Put a flowtex bake folder's image sequences into the selected objects' materials"""

    bl_idname = "flowtex.import_bake"
    bl_label = "Import Bake Folder"

    directory: bpy.props.StringProperty(subtype="DIR_PATH")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        def import_folder():
            objects = [obj for obj in context.selected_objects if obj.type == "MESH"] or (
                [context.active_object] if context.active_object and context.active_object.type == "MESH" else [])
            if not objects:
                raise ExportError("select the mesh object the bake was made on")
            bake = BakeFolder.read(bpy.path.abspath(self.directory))
            import_bake(bake, objects, context.scene)
            return f"imported {bake.frames} frames of {', '.join(bake.sequences)}"

        return run_reported(self, import_folder)


class FLOWTEX_OT_import_usd(bpy.types.Operator):
    """Import a flowtex USD stage (.usda, .usdc, .usdz) with every map playing as a sequence"""

    bl_idname = "flowtex.import_usd"
    bl_label = "Import flowtex USD"

    filepath: bpy.props.StringProperty(subtype="FILE_PATH")
    filter_glob: bpy.props.StringProperty(default="*.usd;*.usda;*.usdc;*.usdz", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        return run_reported(self, lambda: import_stage(bpy.path.abspath(self.filepath), context))


class FLOWTEX_OT_fluid_add(bpy.types.Operator):
    """Add a fluid"""

    bl_idname = "flowtex.fluid_add"
    bl_label = "Add Fluid"

    def execute(self, context):
        fluids = context.scene.flowtex.fluids
        fluid = fluids.add()
        fluid.color = PALETTE[(len(fluids) - 1) % len(PALETTE)]
        return {"FINISHED"}


class FLOWTEX_OT_fluid_remove(bpy.types.Operator):
    """Remove this fluid"""

    bl_idname = "flowtex.fluid_remove"
    bl_label = "Remove Fluid"

    index: bpy.props.IntProperty()

    def execute(self, context):
        context.scene.flowtex.fluids.remove(self.index)
        return {"FINISHED"}


CLASSES = (FLOWTEX_OT_bake, FLOWTEX_OT_cancel, FLOWTEX_OT_import_bake, FLOWTEX_OT_import_usd,
           FLOWTEX_OT_fluid_add, FLOWTEX_OT_fluid_remove)
