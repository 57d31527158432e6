"""Greyscale images in the bake UVs that steer the fluid: obstacle masks, wettability, absorbency.

A map is one image, or on UDIM tiles a set of them named with ``<UDIM>`` (``porous.<UDIM>.png``:
``porous.1001.png``, ``porous.1002.png``, ...), read by :func:`flowtex.udim.read_tile_set` as the
base texture's set is. It is read once on the host (:func:`tile_images`) and sampled on the
device (:class:`UvMap`): each face reads its own tile's image at its UV within that tile, so the
tiles' images may differ in size. Row 0 of an image is its top (v = 1), as image files store
it; UVs outside a tile's square clamp to its border texels.

A tile the set has no file for reads the map's neutral value, what the scene does without the
map there (:func:`steering_maps`: no obstacle, fully wettable, sealed), as a face on a tile the
base texture's set lacks keeps its plain colour; the bake notes which tiles those are. A single
image keeps the meaning it had before tiles were read: it spans tile 1001's square, and a face
on another tile reads its nearest edge (:func:`edge_view`; the bake notes that too).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import warp as wp
from PIL import Image

from flowtex.errors import FlowtexError
from flowtex.udim import FIRST_TILE, TILE_TOKEN, UdimLayout, read_tile_set, tile_origin

NO_OBSTACLE = 0.0
"""An obstacle mask where it has no image: free (solid is 0.5 and up)."""
FULLY_WETTABLE = 1.0
"""The wettability where it has no image: every fluid's whole adhesion, as without the map."""
SEALED = 0.0
"""The absorbency where it has no image: nothing soaks in, as without the map."""


def read_grey(path: str | os.PathLike) -> np.ndarray:
    """The image at ``path`` as grey levels in [0, 1] (black 0, white 1), shape (H, W), float32."""
    with Image.open(path) as image:
        return np.asarray(image.convert("L"), dtype=np.float32) / 255.0


def steering_maps(scene) -> list[tuple[str, Path, float, str]]:
    """``(key, path, neutral value, what it means)`` of each greyscale map ``scene`` (a
    :class:`flowtex.scene.Scene`) steers the fluid with."""
    maps = [(f"obstacles[{i}].image", Path(o.image), NO_OBSTACLE, "no obstacle")
            for i, o in enumerate(scene.obstacles) if o.kind == "mask"]
    if scene.wettability is not None:
        maps.append(("wettability", Path(scene.wettability), FULLY_WETTABLE, "fully wettable"))
    if scene.absorbency is not None:
        maps.append(("absorbency", Path(scene.absorbency), SEALED, "sealed"))
    return maps


def bake_tiles(layout: UdimLayout | None) -> tuple[int, ...]:
    """The tiles the bake UVs lie on: ``layout``'s, or tile 1001 alone without tiles."""
    return (FIRST_TILE,) if layout is None else layout.tiles


def _files_on_tiles(pattern: Path, tiles: tuple[int, ...], read) -> dict:
    """The files of the set ``pattern`` on ``tiles``, each read by ``read``, by tile.

    Raises:
        FlowtexError: No file has that name, or none lies on ``tiles`` (the map would steer nothing).
    """
    found = read_tile_set(pattern, read, tiles)
    if not found:
        raise FlowtexError(f"{pattern}: none of its tiles' files lies on the mesh's UDIM tiles "
                           f"({', '.join(map(str, tiles))}); name the set painted for this mesh's UVs")
    return found


def edge_view(image: np.ndarray, tile: int) -> np.ndarray:
    """What a single ``image`` over tile 1001's square shows on ``tile`` with UVs clamped to its
    border: the image on tile 1001, its last column on the tiles to the right, its top row on the
    tiles above (its top-right texel up and to the right)."""
    column, row = tile_origin(tile)
    if column > 0:
        image = image[:, -1:]
    if row > 0:
        image = image[:1, :]
    return image


def tile_images(path: str | os.PathLike, layout: UdimLayout | None) -> list[np.ndarray | None]:
    """The grey image (:func:`read_grey`) each tile of the bake reads of the map at ``path``, in
    :func:`bake_tiles` order: a set's file for the tile (None where it has none), or a single
    image's :func:`edge_view`.

    Raises:
        FlowtexError: A set with no file, or none on the bake's tiles.
    """
    path, tiles = Path(path), bake_tiles(layout)
    if TILE_TOKEN not in path.name:
        image = read_grey(path)
        return [edge_view(image, tile) for tile in tiles]
    found = _files_on_tiles(path, tiles, read_grey)
    return [found.get(tile) for tile in tiles]


def tile_notes(scene, layout: UdimLayout | None) -> list[str]:
    """What the bake says of ``scene``'s steering maps on ``layout``'s tiles: the tiles a set has
    no file for, and a single image's reach on tiles beyond 1001.

    Raises:
        FlowtexError: A set with no file on the bake's tiles (as :func:`tile_images`).
    """
    tiles = bake_tiles(layout)
    notes = []
    for key, path, neutral, meaning in steering_maps(scene):
        if TILE_TOKEN in path.name:
            files = _files_on_tiles(path, tiles, Path)
            missing = [str(tile) for tile in tiles if tile not in files]
            if missing:
                notes.append(f"{key} {path.name} has no file for tile{'s' * (len(missing) > 1)} {', '.join(missing)}: "
                             f"read there as "
                             f"{neutral:g} ({meaning})")
        elif tiles != (FIRST_TILE,):
            notes.append(f"the {key} image spans the UV square of tile 1001 alone; on the other UDIM tiles it "
                         f"reads its nearest edge (name one image a tile as {path.stem}.<UDIM>{path.suffix})")
    return notes


def face_tile_uvs(surface) -> tuple[np.ndarray, np.ndarray]:
    """Each face of ``surface`` (a :class:`flowtex.surface.Surface`): its corner UVs within its
    own tile, (F, 3, 2) float64, and its tile's index in :func:`bake_tiles`, (F,) int32."""
    uvs = surface.host_face_uvs
    if surface.udim is None:
        return uvs, np.zeros(len(uvs), np.int32)
    return surface.udim.tile_uvs(uvs), surface.udim.face_block.astype(np.int32)


@wp.struct
class UvMap:
    """A greyscale map on the device (:func:`device_map`), one image a tile, or none at all."""

    present: int
    """0 where the scene has no such map: every point reads ``neutral`` (the other arrays are
    placeholders)."""
    neutral: float
    """What a face on a tile without an image reads."""
    pixels: wp.array(dtype=float)
    """Every tile's image, row after row, tile after tile (tiles without one skipped)."""
    tile_start: wp.array(dtype=wp.int32)
    """Each tile's first texel in ``pixels``."""
    tile_shape: wp.array(dtype=wp.vec2i)
    """Each tile's image size (height, width); (0, 0) where the tile has none."""
    face_tile: wp.array(dtype=wp.int32)
    """Each face's tile, an index into ``tile_start``."""
    face_uv: wp.array2d(dtype=wp.vec2)
    """Each face's corner UVs within its tile."""


@wp.func
def map_texel(m: UvMap, face: int, bary: wp.vec3):
    """The index in ``m.pixels`` of the texel under barycentrics ``bary`` of ``face``; -1 where
    its tile has no image."""
    if m.present == 0:
        return -1
    tile = m.face_tile[face]
    shape = m.tile_shape[tile]
    if shape[0] == 0:
        return -1
    uv = bary[0] * m.face_uv[face, 0] + bary[1] * m.face_uv[face, 1] + bary[2] * m.face_uv[face, 2]
    col = wp.clamp(int(uv[0] * float(shape[1])), 0, shape[1] - 1)
    row = wp.clamp(int((1.0 - uv[1]) * float(shape[0])), 0, shape[0] - 1)
    return m.tile_start[tile] + row * shape[1] + col


@wp.func
def map_nearest(m: UvMap, face: int, bary: wp.vec3):
    """The map's texel under barycentrics ``bary`` of ``face``; ``m.neutral`` without an image there."""
    texel = map_texel(m, face, bary)
    if texel < 0:
        return m.neutral
    return m.pixels[texel]


@wp.func
def map_bilinear(m: UvMap, face: int, bary: wp.vec3):
    """The map at barycentrics ``bary`` of ``face``, interpolated bilinearly between the texel
    centres of its tile's image; ``m.neutral`` without an image there."""
    if m.present == 0:
        return m.neutral
    tile = m.face_tile[face]
    shape = m.tile_shape[tile]
    height = shape[0]
    width = shape[1]
    if height == 0:
        return m.neutral
    uv = bary[0] * m.face_uv[face, 0] + bary[1] * m.face_uv[face, 1] + bary[2] * m.face_uv[face, 2]
    x = wp.clamp(uv[0] * float(width) - 0.5, 0.0, float(width - 1))
    y = wp.clamp((1.0 - uv[1]) * float(height) - 0.5, 0.0, float(height - 1))
    col = int(x)
    row = int(y)
    fx = x - float(col)
    fy = y - float(row)
    col1 = wp.min(col + 1, width - 1)
    row1 = wp.min(row + 1, height - 1)
    start = m.tile_start[tile]
    top = (1.0 - fx) * m.pixels[start + row * width + col] + fx * m.pixels[start + row * width + col1]
    bottom = (1.0 - fx) * m.pixels[start + row1 * width + col] + fx * m.pixels[start + row1 * width + col1]
    return (1.0 - fy) * top + fy * bottom


def device_map(images: list[np.ndarray | None] | None, surface, neutral: float) -> UvMap:
    """``images`` (one per tile, :func:`tile_images`; None for no map) on ``surface``'s device,
    reading ``neutral`` where a tile has no image."""
    device = surface.device
    data = UvMap()
    data.neutral = neutral
    data.present = int(images is not None)
    if images is None:
        data.pixels = wp.zeros(1, dtype=float, device=device)
        data.tile_start = wp.zeros(1, dtype=wp.int32, device=device)
        data.tile_shape = wp.zeros(1, dtype=wp.vec2i, device=device)
        data.face_tile = wp.zeros(1, dtype=wp.int32, device=device)
        data.face_uv = wp.zeros((1, 3), dtype=wp.vec2, device=device)
        return data
    sizes = [0 if image is None else image.size for image in images]
    data.pixels = wp.array(np.concatenate([image.ravel() for image in images if image is not None]), dtype=float,
                           device=device)
    data.tile_start = wp.array(np.cumsum([0, *sizes[:-1]]).astype(np.int32), dtype=wp.int32, device=device)
    data.tile_shape = wp.array(np.array([(0, 0) if image is None else image.shape for image in images], np.int32),
                               dtype=wp.vec2i, device=device)
    uvs, tiles = face_tile_uvs(surface)
    data.face_tile = wp.array(tiles, dtype=wp.int32, device=device)
    data.face_uv = wp.array(uvs.astype(np.float32), dtype=wp.vec2, device=device)
    return data


def uv_map(path: str | os.PathLike | None, surface, neutral: float) -> UvMap:
    """The map at ``path`` (None: none) on ``surface``'s tiles and device (:func:`device_map`)."""
    return device_map(None if path is None else tile_images(path, surface.udim), surface, neutral)
