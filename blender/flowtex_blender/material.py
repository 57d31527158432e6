"""A bake folder into an object's materials: image sequences wired into the Principled BSDF.

Every map of the bake becomes an Image Texture node playing its ``<map>.####.png`` (or ``.exr``)
sequence (Source: Image Sequence, Frames: the frames baked, Start Frame: 1, Auto Refresh on),
reading the UV map the bake used; colour maps as sRGB (linear Rec.709 from EXR, which holds them
linear, with alpha Channel Packed, since flowtex's EXR alpha is straight coverage and Blender would
take the colour as premultiplied), every other map as Non-Color. A bake on UDIM tiles gives
tiled images instead (Source: UDIM Tiles, ``<map>.0001.<UDIM>.png``): Blender plays no tiled
image as a sequence, so a
frame-change handler (:func:`show_frame`, registered with the add-on and kept in saved files
through each image's ``flowtex_sequence`` property) points each at the scene frame's files,
frame n of the bake at scene frame n, the last one after it. Where the material's Principled
BSDF is, the maps are wired in:

- ``color`` over the existing Base Color, mixed by its alpha (the fluid's coverage);
- ``wetness`` pulls Roughness towards ``WET_ROUGHNESS``; a baked ``roughness`` map, where the
  engine writes one, drives Roughness itself instead;
- ``normal`` through a Normal Map node into Normal;
- ``height`` through a Displacement node into the Material Output's Displacement (added to what
  fed it), Scale the film thickness height 1 stands for (report.json's ``height_scale_m``) in the
  object's units, Midlevel 0, world space, so the film stands as thick as baked. Blender's
  default method (Bump Only) shades it as bump; with a normal map, which already holds the same
  relief, the material's method becomes Displacement Only, so it is not counted twice (true
  displacement moves only as finely as the mesh is subdivided);
- masks, ``stain``, ``flow``, ``composite`` and ``thickness`` are nodes in a frame, ready to wire.

Nodes this module adds are marked (``node["flowtex"]``) so importing again replaces them, and a
node that sits between an original link and the BSDF is removed with that link put back. An Image
Texture that already reads a bake image (a flowtex USD stage brings one in, showing frame 1) is
turned into the sequence in place and keeps its wiring; the material then already shows the dye.
"""

from __future__ import annotations

import re
from pathlib import Path

import bpy
from bpy.app.handlers import persistent

from .engine import TILE_TOKEN, BakeFolder
from .mesh_export import baked_uv_map

WET_ROUGHNESS = 0.05
"""Roughness of a surface under a water film: a liquid's surface is nearly a mirror."""

SHOWN_AS_BASE = ("color", "composite", "stain")
"""Maps that, already feeding Base Color, mean the material shows the dye."""

_TAG = "flowtex"
_SEQUENCE = "flowtex_sequence"
_BAKE_IMAGE = re.compile(r"^(?P<stem>[A-Za-z0-9_\-]+)\.\d{4}(\.(\d{4}|<UDIM>))?\.(png|exr)$")
_COLUMN = 320
_ROW = 290


def import_bake(bake: BakeFolder, objects, scene) -> None:
    """Wires ``bake`` into every material of ``objects`` (one new material where an object has
    none) and sets the scene's frame range, and its fps when the bake's is known."""
    done = set()
    for obj in objects:
        uv_map = obj.get("flowtex_uv_map") or baked_uv_map(obj)
        if not obj.material_slots or not any(slot.material for slot in obj.material_slots):
            material = bpy.data.materials.new(f"{obj.name} flowtex")
            material.use_nodes = True
            if obj.material_slots:
                obj.material_slots[0].material = material
            else:
                obj.data.materials.append(material)
        for slot in obj.material_slots:
            if slot.material is not None and slot.material.name not in done:
                wire_material(slot.material, bake, uv_map)
                done.add(slot.material.name)
    set_scene_time(scene, bake)
    if bake.tiles:
        # show_frame swaps the tiled images from the render's thread while the viewport may draw
        # them; Blender's handler docs ask for a locked interface then
        scene.render.use_lock_interface = True


def set_scene_time(scene, bake: BakeFolder) -> None:
    """Frames 1 to the bake's, at the bake's fps. Blender's fps is a whole number over a base, so
    a fractional rate like 29.97 becomes 30 / 1.001."""
    scene.frame_start = 1
    scene.frame_end = bake.frames
    if bake.fps:
        scene.render.fps = max(1, round(bake.fps))
        scene.render.fps_base = scene.render.fps / bake.fps


def sequence_image(bake: BakeFolder, stem: str):
    """The Image of one map's sequence, loaded once and shared by every material: an image
    sequence, or on UDIM tiles a tiled image that :func:`show_frame` steps through the frames."""
    if bake.tiles:
        files = str(bake.folder / bake.file_name(stem, "####", TILE_TOKEN))
        # a tiled image's path moves with the frame, so an earlier import's is found by its sequence
        image = next((image for image in bpy.data.images
                      if image.get(_SEQUENCE) is not None and image[_SEQUENCE]["files"] == files), None)
        imported_before = image is not None
        if image is None:
            image = bpy.data.images.load(str(bake.folder / bake.file_name(stem, 1)), check_existing=True)
            # Blender finds the other tiles from the first one's name, and names them <UDIM>
            image.source = "TILED"
        image[_SEQUENCE] = {"files": files, "frames": bake.sequences[stem]}
        show_frame(bpy.context.scene)
        if imported_before:
            # the folder was baked again: show_frame reloads only when the frame's path changes
            refresh_tiles(image, bake.tiles)
    else:
        image = bpy.data.images.load(str(bake.folder / bake.file_name(stem, 1)), check_existing=True)
        image.source = "SEQUENCE"
    exr = bake.extensions.get(stem) == "exr"
    image.colorspace_settings.name = ("Linear Rec.709" if exr else "sRGB") if bake.is_color(stem) else "Non-Color"
    # the alpha of color and stain is coverage, not a premultiplied matte; Blender takes an EXR's
    # colour as premultiplied whatever Straight says, so the dye kept under zero alpha would glow
    # through: read as Channel Packed, RGB and alpha come as the file holds them
    image.alpha_mode = "CHANNEL_PACKED" if exr else "STRAIGHT"
    return image


def refresh_tiles(image, tiles: tuple[int, ...]) -> None:
    """Reads a tiled image's files again and gives it exactly ``tiles``: a bake made again may
    have added tiles or dropped some, and Blender keeps a tiled image's tile list until told."""
    image.reload()
    for number in tiles:
        if image.tiles.get(number) is None:
            image.tiles.new(tile_number=number)
    # added first: Blender keeps an image's last tile
    for number in [tile.number for tile in image.tiles if tile.number not in tiles]:
        image.tiles.remove(image.tiles.get(number))


@persistent
def show_frame(scene, depsgraph=None) -> None:
    """Points every tiled bake image at the files of ``scene``'s current frame: frame n at scene
    frame n, the first before frame 1 and the last after the bake's end, as the sequences hold."""
    for image in bpy.data.images:
        sequence = image.get(_SEQUENCE)
        if sequence is None or image.source != "TILED":
            continue
        frame = min(max(scene.frame_current, 1), int(sequence["frames"]))
        path = str(sequence["files"]).replace("####", f"{frame:04d}")
        if image.filepath != path:
            image.filepath = path  # reloads every tile


def play_sequence(node, image, frames: int) -> None:
    """Makes an Image Texture node step through ``image``'s files: file n at scene frame n (a
    tiled image steps by :func:`show_frame` instead, and ignores these settings)."""
    node.image = image
    user = node.image_user
    user.frame_duration = frames
    user.frame_start = 1
    user.frame_offset = 0
    user.use_cyclic = False
    user.use_auto_refresh = True
    # the atlas has nothing past its edges; clamp as the USD stage does
    node.extension = "EXTEND"


def wire_material(material, bake: BakeFolder, uv_map: str) -> None:
    """Puts ``bake``'s sequences into ``material``; see the module docstring."""
    material.use_nodes = True
    tree = material.node_tree
    _remove_added_nodes(tree)
    if "flowtex_displacement_method" in material:
        material.displacement_method = material.pop("flowtex_displacement_method")
    bsdf = _principled(tree)
    converted = _convert_bake_images(tree, bake)
    origin = (bsdf.location.x - 3 * _COLUMN, bsdf.location.y) if bsdf else (-3 * _COLUMN, 0.0)

    uv = _add(tree, "ShaderNodeUVMap", "flowtex UV", (origin[0] - _COLUMN, origin[1]))
    uv.uv_map = uv_map
    textures = {}
    output = _material_output(tree)
    for row, stem in enumerate(s for s in bake.sequences if s not in converted):
        node = _add(tree, "ShaderNodeTexImage", f"flowtex {stem}", (origin[0], origin[1] - row * _ROW))
        node.label = stem
        play_sequence(node, sequence_image(bake, stem), bake.sequences[stem])
        tree.links.new(uv.outputs["UV"], node.inputs["Vector"])
        textures[stem] = node
    if bsdf is not None:
        _wire_into_bsdf(tree, bsdf, textures, converted, origin)
    scale = bake.height_displacement_scale
    if "height" in textures and output is not None and scale is not None:
        _wire_displacement(material, output, textures["height"], scale, (origin[0] + _COLUMN * 1.5,
                                                                           origin[1] - 3 * _ROW))
    spare = [node for stem, node in textures.items() if not any(link for out in node.outputs for link in out.links)]
    if spare:
        frame = _add(tree, "NodeFrame", "flowtex maps", origin)
        frame.label = "flowtex maps to wire (masks, stain, flow...)"
        for node in spare:
            node.parent = frame


def _wire_into_bsdf(tree, bsdf, textures: dict, converted: dict, origin) -> None:
    links = tree.links
    x, y = origin[0] + _COLUMN * 1.5, origin[1]
    base = bsdf.inputs["Base Color"]
    shows_dye = base.is_linked and any(base.links[0].from_node == converted.get(stem) for stem in SHOWN_AS_BASE)
    if "color" in textures and not shows_dye:
        mix = _insert_mix(tree, base, "RGBA", "flowtex colour over base", (x, y))
        links.new(textures["color"].outputs["Alpha"], _socket(mix.inputs, "Factor_Float"))
        links.new(textures["color"].outputs["Color"], _socket(mix.inputs, "B_Color"))

    roughness = bsdf.inputs["Roughness"]
    if "roughness" in textures:
        _insert_passthrough(tree, roughness, textures["roughness"], "Color", None)
    elif "wetness" in textures:
        mix = _insert_mix(tree, roughness, "FLOAT", "flowtex wet roughness", (x, y - _ROW))
        links.new(textures["wetness"].outputs["Color"], _socket(mix.inputs, "Factor_Float"))
        _socket(mix.inputs, "B_Float").default_value = WET_ROUGHNESS

    normal_input = bsdf.inputs["Normal"]
    if "normal" in textures:
        normal_map = _add(tree, "ShaderNodeNormalMap", "flowtex normal map", (x, y - 2 * _ROW))
        normal_map.space = "TANGENT"
        normal_map.uv_map = tree.nodes["flowtex UV"].uv_map
        links.new(textures["normal"].outputs["Color"], normal_map.inputs["Color"])
        _insert_passthrough(tree, normal_input, normal_map, "Normal", None)


def _wire_displacement(material, output, height, scale: float, location) -> None:
    """The height map through a Displacement node (``scale`` object units per unit height) into
    the output's Displacement, added to what fed it; Displacement Only where a normal map shades."""
    tree = material.node_tree
    displacement = _add(tree, "ShaderNodeDisplacement", "flowtex displacement", location)
    displacement.space = "WORLD"
    displacement.inputs["Midlevel"].default_value = 0.0
    displacement.inputs["Scale"].default_value = scale
    tree.links.new(height.outputs["Color"], displacement.inputs["Height"])
    target = output.inputs["Displacement"]
    if target.is_linked:
        add = _add(tree, "ShaderNodeVectorMath", "flowtex displacement sum", (location[0] + _COLUMN * 0.6, location[1]))
        add.operation = "ADD"
        tree.links.new(displacement.outputs["Displacement"], add.inputs[1])
        _insert_passthrough(tree, target, add, "Vector", "Vector")
    else:
        tree.links.new(displacement.outputs["Displacement"], target)
    if "flowtex normal map" in tree.nodes and material.displacement_method != "DISPLACEMENT":
        material["flowtex_displacement_method"] = material.displacement_method
        material.displacement_method = "DISPLACEMENT"


def _material_output(tree):
    """The Material Output that renders, None where the tree has none."""
    outputs = [node for node in tree.nodes if node.bl_idname == "ShaderNodeOutputMaterial"]
    return next((node for node in outputs if node.is_active_output), outputs[0] if outputs else None)


def _insert_mix(tree, target, data_type: str, name: str, location):
    """A Mix node between ``target`` and what fed it: A is the old value, B the flowtex one."""
    mix = _add(tree, "ShaderNodeMix", name, location)
    mix.data_type = data_type
    mix.blend_type = "MIX"
    kind = "Color" if data_type == "RGBA" else "Float"
    _insert_passthrough(tree, target, mix, f"Result_{kind}", f"A_{kind}")
    return mix


def _insert_passthrough(tree, target, node, output: str, passthrough: str | None) -> None:
    """Feeds ``target`` from ``node``'s ``output``; what fed ``target`` before (a link or its
    value) moves to ``node``'s ``passthrough`` input, which removal puts back."""
    out_socket = _socket(node.outputs, output)
    if passthrough is not None:
        keep = _socket(node.inputs, passthrough)
        if target.is_linked:
            tree.links.new(target.links[0].from_socket, keep)
        elif hasattr(target, "default_value") and hasattr(keep, "default_value"):
            value = target.default_value
            keep.default_value = value if isinstance(value, float) else tuple(value)[:len(keep.default_value)]
        node["flowtex_passthrough"] = passthrough
    tree.links.new(out_socket, target)


def _remove_added_nodes(tree) -> None:
    """Removes the nodes an earlier import added, putting back the links they sat in."""
    added = [node for node in tree.nodes if node.get(_TAG)]
    for node in added:
        passthrough = node.get("flowtex_passthrough")
        if not passthrough:
            continue
        keep = _socket(node.inputs, passthrough)
        for out_socket in node.outputs:
            for link in list(out_socket.links):
                target = link.to_socket
                if keep.is_linked:
                    tree.links.new(keep.links[0].from_socket, target)
                elif hasattr(target, "default_value"):
                    value = keep.default_value
                    target.default_value = value if isinstance(value, float) else tuple(value)[:len(target.default_value)]
    for node in added:
        tree.nodes.remove(node)


def _convert_bake_images(tree, bake: BakeFolder) -> dict:
    """Image Texture nodes that already read a bake image, made to play its sequence, by stem."""
    converted = {}
    for node in tree.nodes:
        if node.bl_idname != "ShaderNodeTexImage" or node.image is None or node.get(_TAG):
            continue
        match = _BAKE_IMAGE.match(Path(bpy.path.abspath(node.image.filepath)).name)
        if match and match["stem"] in bake.sequences:
            stem = match["stem"]
            play_sequence(node, sequence_image(bake, stem), bake.sequences[stem])
            converted[stem] = node
    return converted


def _principled(tree):
    """The Principled BSDF that reaches the material output; one is made when the tree has no shader."""
    bsdfs = [node for node in tree.nodes if node.bl_idname == "ShaderNodeBsdfPrincipled"]
    if bsdfs:
        return bsdfs[0]
    output = next((node for node in tree.nodes if node.bl_idname == "ShaderNodeOutputMaterial"), None)
    if output is None:
        output = tree.nodes.new("ShaderNodeOutputMaterial")
    if output.inputs["Surface"].is_linked:
        return None  # another shader: the maps are added, the wiring left to the user
    bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (output.location.x - 300, output.location.y)
    tree.links.new(bsdf.outputs["BSDF"], output.inputs["Surface"])
    return bsdf


def _add(tree, kind: str, name: str, location):
    node = tree.nodes.new(kind)
    node.name = name
    node.location = location
    node[_TAG] = True
    return node


def _socket(sockets, identifier: str):
    return next(s for s in sockets if s.identifier == identifier)

