"""flowtex for Blender: bake fluids over the active object with the flowtex engine, and play the
baked maps in its material.

The add-on never imports flowtex itself; it runs the engine as a background process (the
flowtex on PATH, or the Python set in the add-on's preferences). See engine.py.
"""

import bpy

from . import material, operators, panel, properties

_CLASSES = (properties.FlowtexPreferences, properties.FlowtexFluid, properties.FlowtexSettings,
            *operators.CLASSES, panel.VIEW3D_PT_flowtex)


def register():
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.flowtex = bpy.props.PointerProperty(type=properties.FlowtexSettings)
    # tiled bake images step through their frames on every frame change (material.show_frame)
    bpy.app.handlers.frame_change_pre.append(material.show_frame)


def unregister():
    if material.show_frame in bpy.app.handlers.frame_change_pre:
        bpy.app.handlers.frame_change_pre.remove(material.show_frame)
    if operators.job is not None:
        operators.job.process.cancel()
        operators.job = None
    if bpy.app.timers.is_registered(operators.tick):
        bpy.app.timers.unregister(operators.tick)
    del bpy.types.Scene.flowtex
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
