"""Particles sorted by the grid cell they lie in, for neighbour sums that read memory in order.

A GPU reads a neighbour's position, velocity and density once per pair. When particles sit in
memory in the order they were seeded (or at random), every one of those reads is its own trip to
memory; sorted by cell, the neighbours of the threads of one warp lie in the same few cache
lines. Each step the particles' cells are folded into a table of slots (as in Warp's HashGrid),
the particles sorted by slot (a radix sort), and the quantities the sums read are gathered into sorted copies.
A particle's neighbours within ``cell`` are then the particles of the 27 cells around its own. The
table never folds the z axis, so the three cells along z of each of the nine rows around a cell are
three consecutive slots whose particles lie together: the sums read nine ranges, not 27.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from flowtex.state import State
from flowtex.surface import Surface


@wp.func
def cell_of_point(x: wp.vec3, lower: wp.vec3, inv_cell: float, dims: wp.vec3i):
    """The cell of a point; along z kept one cell inside the table's ends, so the cells beside it
    never wrap around (a point that strays beyond the box shares the end cell with its neighbours)."""
    c = (x - lower) * inv_cell
    return wp.vec3i(int(wp.floor(c[0])), int(wp.floor(c[1])), wp.clamp(int(wp.floor(c[2])), 1, dims[2] - 2))


@wp.func
def cell_slot(cell: wp.vec3i, dims: wp.vec3i):
    """Slot of a cell in the table: each axis folded onto the table's, as Warp's HashGrid does,
    so the 27 cells around any cell land in 27 different slots (every axis has at least 3)."""
    x = ((cell[0] % dims[0]) + dims[0]) % dims[0]
    y = ((cell[1] % dims[1]) + dims[1]) % dims[1]
    z = ((cell[2] % dims[2]) + dims[2]) % dims[2]
    return (x * dims[1] + y) * dims[2] + z


@wp.kernel
def eval_cell_slots(
    particle_x: wp.array(dtype=wp.vec3),
    lower: wp.vec3,
    inv_cell: float,
    dims: wp.vec3i,
    slot_keys: wp.array(dtype=wp.int32),
    sorted_particle: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    slot_keys[i] = cell_slot(cell_of_point(particle_x[i], lower, inv_cell, dims), dims)
    sorted_particle[i] = i


@wp.kernel
def clear_slot_ranges(
    slot_keys: wp.array(dtype=wp.int32),
    slot_start: wp.array(dtype=wp.int32),
    slot_end: wp.array(dtype=wp.int32),
):
    """Empties the slots the last build filled (cheaper than clearing a table of many more slots)."""
    slot = slot_keys[wp.tid()]
    slot_start[slot] = 0
    slot_end[slot] = 0


@wp.kernel
def find_slot_ranges(
    slot_keys: wp.array(dtype=wp.int32),
    count: int,
    slot_start: wp.array(dtype=wp.int32),
    slot_end: wp.array(dtype=wp.int32),
):
    """Where each occupied slot's particles begin and end in sorted order."""
    k = wp.tid()
    slot = slot_keys[k]
    if k == 0 or slot_keys[k - 1] != slot:
        slot_start[slot] = k
    if k == count - 1 or slot_keys[k + 1] != slot:
        slot_end[slot] = k + 1


@wp.kernel
def gather_sorted_particles(
    sorted_particle: wp.array(dtype=wp.int32),
    particle_x: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    sorted_x: wp.array(dtype=wp.vec3),
    sorted_v: wp.array(dtype=wp.vec3),
    sorted_normal: wp.array(dtype=wp.vec3),
    sorted_fluid: wp.array(dtype=wp.int32),
):
    k = wp.tid()
    i = sorted_particle[k]
    sorted_x[k] = particle_x[i]
    sorted_v[k] = particle_v[i]
    sorted_normal[k] = face_normal[particle_face[i]]
    sorted_fluid[k] = particle_fluid[i]


@wp.struct
class SortedCellsArrays:
    """What the neighbour kernels read: the table and the particles in sorted order."""

    slot_start: wp.array(dtype=wp.int32)
    slot_end: wp.array(dtype=wp.int32)
    dims: wp.vec3i
    lower: wp.vec3
    inv_cell: float
    sorted_particle: wp.array(dtype=wp.int32)
    x: wp.array(dtype=wp.vec3)
    v: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    fluid: wp.array(dtype=wp.int32)


# Slots per particle at most: enough that cells rarely share a slot, little enough to fit memory.
SLOTS_PER_PARTICLE = 8


def table_dims(bounds, cell: float, particle_count: int) -> list[int]:
    """Slots per axis: one per cell across the bounding box and one more each side. x and y are
    scaled down evenly when the table would pass SLOTS_PER_PARTICLE per particle, to at least 3
    (no two of a cell's 27 neighbours then share a slot); z never is, so a row of three cells
    along z is three consecutive slots."""
    lower, upper = (np.asarray(b, dtype=np.float64) for b in bounds)
    dims = np.floor((upper - lower) / cell) + 3.0
    budget = max(27.0, SLOTS_PER_PARTICLE * particle_count)
    if np.prod(dims) > budget:
        dims[:2] *= np.sqrt(budget / np.prod(dims))
    return [int(max(3, d)) for d in np.floor(dims)]


@wp.func
def row_span(cells: SortedCellsArrays, cell: wp.vec3i, row: int):
    """The sorted particles of the ``row``-th (0 to 8) row of three cells along z around and
    including ``cell``, as one range [start, end): the row's slots are consecutive, so their
    particles lie together, from the first non-empty slot's start to the last one's end."""
    first = cell_slot(cell + wp.vec3i(row // 3 - 1, row % 3 - 1, -1), cells.dims)
    start_0 = cells.slot_start[first]
    end_0 = cells.slot_end[first]
    start_1 = cells.slot_start[first + 1]
    end_1 = cells.slot_end[first + 1]
    start_2 = cells.slot_start[first + 2]
    end_2 = cells.slot_end[first + 2]
    # empty slots read [0, 0): an all-empty row gives [0, 0) too
    start = start_2
    end = end_0
    if end_1 > start_1:
        start = start_1
        end = end_1
    if end_0 > start_0:
        start = start_0
    if end_2 > start_2:
        end = end_2
    return wp.vec2i(start, end)


class SortedCells:
    """The particles of a surface sorted by cells of width ``cell``, rebuilt by :meth:`build`.

    Every launch reads and writes device arrays only, so a step that builds it can be captured
    as a CUDA graph.
    """

    def __init__(self, surface: Surface, particle_count: int, cell: float):
        device = surface.device
        self.count = particle_count
        dims = table_dims(surface.bounds, cell, particle_count)
        slots = int(np.prod(dims))
        # the radix sort works in place on arrays twice the length it sorts
        self.slot_keys = wp.zeros(2 * particle_count, dtype=wp.int32, device=device)
        self.sorted_particle_scratch = wp.zeros(2 * particle_count, dtype=wp.int32, device=device)
        arrays = SortedCellsArrays()
        arrays.slot_start = wp.zeros(slots, dtype=wp.int32, device=device)
        arrays.slot_end = wp.zeros(slots, dtype=wp.int32, device=device)
        arrays.dims = wp.vec3i(*dims)
        # one cell below the box, so a point's z cell is at least 1 and the cell below it has a slot
        arrays.lower = wp.vec3(*(np.asarray(surface.bounds[0]) - cell))
        arrays.inv_cell = 1.0 / cell
        arrays.sorted_particle = self.sorted_particle_scratch[:particle_count]
        arrays.x = wp.zeros(particle_count, dtype=wp.vec3, device=device)
        arrays.v = wp.zeros(particle_count, dtype=wp.vec3, device=device)
        arrays.normal = wp.zeros(particle_count, dtype=wp.vec3, device=device)
        arrays.fluid = wp.zeros(particle_count, dtype=wp.int32, device=device)
        self.arrays = arrays
        self.device = device

    def build(self, state: State, particle_fluid: wp.array, face_normal: wp.array) -> None:
        a, n = self.arrays, self.count
        # empty slots read as the empty range [0, 0)
        wp.launch(clear_slot_ranges, dim=n, inputs=[self.slot_keys], outputs=[a.slot_start, a.slot_end],
                  device=self.device)
        wp.launch(eval_cell_slots, dim=n, inputs=[state.particle_x, a.lower, a.inv_cell, a.dims],
                  outputs=[self.slot_keys, self.sorted_particle_scratch], device=self.device)
        wp.utils.radix_sort_pairs(self.slot_keys, self.sorted_particle_scratch, n)
        wp.launch(find_slot_ranges, dim=n, inputs=[self.slot_keys, n], outputs=[a.slot_start, a.slot_end],
                  device=self.device)
        wp.launch(gather_sorted_particles, dim=n,
                  inputs=[a.sorted_particle, state.particle_x, state.particle_v, state.particle_face, particle_fluid,
                          face_normal],
                  outputs=[a.x, a.v, a.normal, a.fluid], device=self.device)
