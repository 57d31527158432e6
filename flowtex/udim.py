"""UDIM tiles: UVs laid out over several unit squares, one image per square.

Tile ``1001 + floor(u) + 10 floor(v)`` is the unit square ``[floor(u), floor(u) + 1] x [floor(v),
floor(v) + 1]`` (Mari's numbering, which Blender, Houdini, Substance, USD and Nuke share): ten tiles
a row in u, rows upwards in v. A face belongs to the tile its UV centroid lies in and must lie in
that tile as a whole; a face reaching over a tile edge repeats a texture rather than placing
islands on tiles.

For the bake the occupied tiles are stacked into one tall image, tile ``k`` of ``T`` in rows
``k R .. (k + 1) R - 1`` of an ``R`` x ``T R`` image, so the texel map, the baker and its images
stay one array each; the writer cuts the image back into one file per tile.
"""

import glob
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from flowtex.errors import FlowtexError

FIRST_TILE = 1001
TILES_PER_ROW = 10

EDGE_TOLERANCE = 1.0e-4
"""How far [UV units] a face's corner may lie past its tile's edge (float error in exported UVs)."""

TILE_TOKEN = "<UDIM>"
"""The tile number's place in a file name pattern, as USD, Blender and Houdini read it."""


@dataclass(frozen=True)
class UdimLayout:
    """Which tile each face lies on, and where the tiles sit in the stacked bake image."""

    tiles: tuple[int, ...]
    """The occupied tiles' numbers, ascending; tile ``k`` is block ``k`` of the stacked image."""
    face_block: np.ndarray
    """Each face's block (index into ``tiles``), shape (F,), int64."""

    def tile_uvs(self, face_uvs: np.ndarray) -> np.ndarray:
        """``face_uvs`` (F, 3, 2) within each face's own tile: its tile's corner moved to (0, 0)."""
        origin = np.array([tile_origin(tile) for tile in self.tiles], np.float64)[self.face_block]
        return face_uvs - origin[:, None, :]

    def stacked_uvs(self, face_uvs: np.ndarray) -> np.ndarray:
        """``face_uvs`` moved into the stacked image's UV square: each face's tile onto block
        ``k``, the top ``1 / T`` of the square for ``k = 0``, so texel rows follow the blocks."""
        local = self.tile_uvs(face_uvs)
        count = len(self.tiles)
        row_from_bottom = count - 1 - self.face_block
        return np.stack([local[..., 0], (local[..., 1] + row_from_bottom[:, None]) / count], axis=-1)

    def split(self, image: np.ndarray):
        """The stacked ``image`` (rows first) as ``(tile, view)`` pairs, one per tile."""
        return zip(self.tiles, np.split(image, len(self.tiles), axis=0))


def tile_origin(tile: int) -> tuple[int, int]:
    """The UV of tile ``tile``'s lower-left corner."""
    row, column = divmod(tile - FIRST_TILE, TILES_PER_ROW)
    return column, row


def udim_layout(face_uvs: np.ndarray) -> tuple[UdimLayout | None, str]:
    """The UDIM layout of ``face_uvs``, or None and why they aren't one.

    Args:
        face_uvs: UV per face corner, shape (F, 3, 2), finite.

    Returns:
        ``(layout, "")`` when every face lies on one tile of columns 0-9 and rows 0 up, else
        ``(None, reason)`` with the first face that does not.
    """
    face_uvs = np.asarray(face_uvs, np.float64)
    cell = np.floor(face_uvs.mean(axis=1))
    low, high = face_uvs.min(axis=1) - cell, face_uvs.max(axis=1) - cell
    spans = np.flatnonzero(((low < -EDGE_TOLERANCE) | (high > 1.0 + EDGE_TOLERANCE)).any(axis=1))
    if len(spans):
        face = int(spans[0])
        return None, f"{len(spans)} faces reach over a tile edge (face {face}: u {face_uvs[face, :, 0].min():.3g}.." \
                     f"{face_uvs[face, :, 0].max():.3g}), so the UVs repeat a texture"
    outside = np.flatnonzero((cell[:, 0] < 0) | (cell[:, 0] >= TILES_PER_ROW) | (cell[:, 1] < 0))
    if len(outside):
        face = int(outside[0])
        return None, (f"face {face} lies in the UV cell ({cell[face, 0]:.0f}, {cell[face, 1]:.0f}), "
                      "which no UDIM tile covers")
    tiles, face_block = np.unique(tile_of_cells(cell), return_inverse=True)
    return UdimLayout(tuple(int(t) for t in tiles), face_block.reshape(-1)), ""


def single_tile_layout(face_count: int) -> UdimLayout:
    """Every face on tile 1001: UVs in [0, 1] baked with UDIM names."""
    return UdimLayout((FIRST_TILE,), np.zeros(face_count, np.int64))


def tile_of_cells(cell: np.ndarray) -> np.ndarray:
    """The tile numbers of UV cells ``cell`` (N, 2): ``(floor(u), floor(v))``; -1 for cells no
    tile covers (u outside the ten columns, v below 0, or not finite)."""
    cell = np.asarray(cell, np.float64)
    covered = np.isfinite(cell).all(axis=1) & (cell[:, 0] >= 0) & (cell[:, 0] < TILES_PER_ROW) & (cell[:, 1] >= 0)
    number = np.full(len(cell), -1, np.int64)
    number[covered] = (FIRST_TILE + cell[covered, 0] + TILES_PER_ROW * cell[covered, 1]).astype(np.int64)
    return number


def tile_files(pattern: Path) -> dict[int, Path]:
    """The files of a UDIM file set named ``pattern`` (``TILE_TOKEN`` in its name where each file
    has its four-digit tile number, 1001 and up), by tile, ascending."""
    head, tail = pattern.name.split(TILE_TOKEN, 1)
    found = {}
    for path in pattern.parent.glob(f"{glob.escape(head)}[1-9][0-9][0-9][0-9]{glob.escape(tail)}"):
        number = int(path.name[len(head):len(head) + 4])
        if number >= FIRST_TILE and path.is_file():
            found[number] = path
    return dict(sorted(found.items()))


Read = TypeVar("Read")


def read_tile_set(pattern: Path, read: Callable[[Path], Read], tiles: tuple[int, ...] | None = None) -> dict[int, Read]:
    """Each file of the UDIM set named ``pattern`` (``albedo.<UDIM>.png``) read by ``read``, by
    tile; only those of ``tiles`` when given (a tile the set has no file for is left out).

    Raises:
        FlowtexError: No file has that name.
    """
    files = tile_files(pattern)
    if not files:
        raise FlowtexError(f"{pattern}: no UDIM tiles of that name ({pattern.name.replace(TILE_TOKEN, '1001')}, ...); "
                           "check the name and folder")
    return {tile: read(file) for tile, file in files.items() if tiles is None or tile in tiles}
