"""Baking particles into UV textures: SPH sums at every texel's point on the surface.

Every texel covered by the UV map stands for a 3D point on the surface. The baker sums the
SPH contributions of the particles within a smoothing length of that point, in 3D, not in UV,
so a particle next to a seam reaches the texels on both sides of it and seams don't show.

Maps, per frame (the ``maps`` option picks which are written):
- color: RGBA, sRGB. RGB is the dye mixed by each fluid's share at the texel, alpha the coverage.
- stain: RGBA; where fluid has ever been, in the colour it left last.
- wetness: greyscale; coverage that fades over ``dry_time`` once the fluid has gone.
- mask: one greyscale image per fluid, that fluid's coverage.
- flow: RGB; the flow direction in UV space in RG (0.5 is still, V up), speed as length.
- composite: RGB; colour laid over the asset's own base texture.
- thickness: the film's thickness [m], linear: the fluid's plus the dried residue's.
- height: the thickness over ``height_scale`` in [0, 1], for bump and displacement.
- normal: tangent-space normal of the surface displaced by the thickness (MikkTSpace frames,
  flowtex/tangents.py), RGB = 0.5 + 0.5 n; green is +V (OpenGL) or -V (DirectX).
- roughness: the dry surface's roughness, glossier where wet.

The maps are composed on the same device as the sums (:meth:`Baker.compose`), each straight
into its image (8-bit for the colour maps, masks, wetness and flow, float32 for the others,
which :class:`flowtex.images.MapFile` turns into 16-bit PNG or EXR), and a frame's images come
to the host in one copy.

Film thickness. A particle of fluid f carries the area A_j = m_j / rho_0,f it covers at rest
(the masses make the density at rest rho_0, particles.py) and the volume V_j = A_j d_f, with
d_f the fluid's ``film_thickness``. The thickness at a surface point is the SPH estimate
t(x) = sum_j V_j W(|x - x_j|) = sum_f d_f phi_f(x), with phi_f the fluid fraction the other maps
use, so it integrates to the volume over the surface (W integrates to 1 in 2D) and is d_f inside
a film at rest; the residue a drying film leaves (issue 17) adds to it per texel. The normal
map's slope is the exact gradient of the same sum, grad t = sum_j V_j grad W, which, unlike
differences between texels, is the same on both sides of a UV seam; the residue's slope is
taken the same way, from the residue smoothed over the footprint (:func:`splat_residue_slope`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import PIL.Image
import warp as wp

from flowtex.budget import RESIDUE_BLOCK_LENGTH, trail_slices_at_once
from flowtex.images import SRGB8_OF_LINEAR12, MapFile, linear_to_srgb8, srgb_to_linear
from flowtex.mesh_io import MeshData
from flowtex.particles import ParticleModel
from flowtex.scene import Scene
from flowtex.sph import FACING_COS, grad_w_poly6, poly6_constant, w_poly6
from flowtex.state import State
from flowtex.surface import Surface, point_on_face
from flowtex.tangents import corner_normals, corner_tangent_frames
from flowtex.texels import TexelMap, texel_surface_area
from flowtex.udim import TILE_TOKEN, tile_of_cells
from flowtex.uv import uv_metrics

# The texel cells are coarsened beyond this many (64 MiB of cell starts).
MAX_TEXEL_CELLS = 1 << 24
# The trail sweeps the time between two frames in slices in which the longest path runs at most
# this many smoothing lengths d: a sheet's fraction then reads phi (1 + (32/35)(4/pi) d) = 1.29 phi
# at most over an instant's (each particle's kernel drawn along d of path; the coverage is full
# from 0.6 anyway), and a lone particle's exactly its kernel at its closest pass. No more slices
# than the cap, whatever the fluid's speed.
TRAIL_SLICE_LENGTH = 0.25
TRAIL_SLICES_MAX = 16
# Coverage is the SPH estimate of the fluid fraction (1 inside the fluid, 0 outside); alpha
# rises smoothly between these fractions, so a lone particle leaves a faint mark and a film a
# solid one with a soft edge about one smoothing length wide.
COVERAGE_EDGE = (0.15, 0.6)
# Roughness of a wet surface: a water film is smooth well below a wavelength of light, so it
# reflects almost like a mirror whatever the surface under it (the usual look-dev value; the
# roughness map mixes from the scene's base_roughness to it by the wetness).
WET_ROUGHNESS = 0.05
# The height map's full scale in film thicknesses of the thickest fluid: a film compressed or
# pooled to twice its rest depth still fits without clipping.
HEIGHT_SCALE_PER_FILM = 2.0
# A frame's image buffer is this many bytes wide and as many rows as it takes: Warp sizes each
# dimension in 32 bits, and a frame of float maps at 8192 x 8192 is over 2 GiB.
FRAME_BUFFER_ROW_BYTES = 1 << 20
# How each map's composed texels are stored ("encoding"), and their depth in PNG and EXR files
# (see flowtex/images.py MapFile): 16-bit PNG where 8 bits would band (slopes and heights of a
# thin film), 8-bit where a map blends or masks; EXR float where the values span decades.
MAP_ENCODINGS = {
    "color": ("srgb8", 8, "half"), "stain": ("srgb8", 8, "half"), "composite": ("srgb8", 8, "half"),
    "wetness": ("linear8", 8, "half"), "mask": ("linear8", 8, "half"), "flow": ("linear8", 8, "half"),
    "thickness": ("metres", 16, "float"), "height": ("unit", 16, "float"), "normal": ("unit", 16, "half"),
    "roughness": ("unit", 8, "half"),
}


@wp.kernel
def eval_texel_points(
    points: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    face_normal: wp.array(dtype=wp.vec3),
    covered: wp.array(dtype=wp.int32),
    texel_face: wp.array(dtype=wp.int32),
    texel_bary: wp.array(dtype=wp.vec3),
    texel_x: wp.array(dtype=wp.vec3),
    texel_normal: wp.array(dtype=wp.vec3),
):
    """3D point and normal of every covered texel, from its face and barycentrics."""
    t = wp.tid()
    face = texel_face[covered[t]]
    texel_x[t] = point_on_face(points, faces[face], texel_bary[covered[t]])
    texel_normal[t] = face_normal[face]


@wp.func
def distance_to_segment(x: wp.vec3, a: wp.vec3, b: wp.vec3):
    ab = b - a
    length_sq = wp.dot(ab, ab)
    s = float(0.0)
    if length_sq > 0.0:
        s = wp.clamp(wp.dot(x - a, ab) / length_sq, 0.0, 1.0)
    return wp.length(x - (a + s * ab))


@wp.func
def cell_of(x: wp.vec3, origin: wp.vec3, inv_cell: float, dims: wp.vec3i):
    c = (x - origin) * inv_cell
    return wp.vec3i(wp.clamp(int(wp.floor(c[0])), 0, dims[0] - 1), wp.clamp(int(wp.floor(c[1])), 0, dims[1] - 1),
                    wp.clamp(int(wp.floor(c[2])), 0, dims[2] - 1))


@wp.struct
class TexelCellsArrays:
    """The covered texels' surface points in their grid of cells, as the splat sees them; see
    :class:`TexelCells`."""

    cell_start: wp.array(dtype=wp.int32)
    dims: wp.vec3i
    origin: wp.vec3
    inv_cell: float
    texel_x: wp.array(dtype=wp.vec3)
    texel_normal: wp.array(dtype=wp.vec3)


@wp.kernel
def splat_particles_to_texels(
    cells: TexelCellsArrays,
    particle_x: wp.array(dtype=wp.vec3),
    previous_x: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
    particle_airborne: wp.array(dtype=wp.int32),
    previous_airborne: wp.array(dtype=wp.int32),
    with_airborne: int,
    particle_face: wp.array(dtype=wp.int32),
    particle_bary: wp.array(dtype=wp.vec3),
    particle_fluid: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    face_normal: wp.array(dtype=wp.vec3),
    fluid_volume: wp.array(dtype=float),
    fluid_film: wp.array(dtype=float),
    particle_volume: wp.array(dtype=wp.float64),
    fluid_parcel_volume: wp.array(dtype=wp.float64),
    with_volume: int,
    radius: float,
    poly6: float,
    per_fluid: int,
    with_velocity: int,
    with_trail: int,
    with_slope: int,
    steady_length: float,
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    texel_velocity: wp.array(dtype=wp.vec3),
    texel_slope: wp.array(dtype=wp.vec3),
    trail_start: wp.array(dtype=wp.vec3),
    trail_end: wp.array(dtype=wp.vec3),
    trail_volume: wp.array(dtype=float),
    trail_length_max: wp.array(dtype=float),
    texel_steady: wp.array(dtype=float),
    texel_steady_fluid: wp.array2d(dtype=float),
):
    """Fluid fraction :math:`\\phi(x_t) = \\sum_j (m_j / \\rho_{0,j}) W_{poly6}(|x_t - x_j|)` at each
    texel's point x_t, split by fluid when ``per_fluid``, with the fraction-weighted velocity
    when ``with_velocity``; with ``with_trail`` each particle's piece of path since the last
    frame, its volume (0 where it marks nothing) and the longest piece, from which
    :func:`splat_trail_slices` sweeps stains and wetness along the paths; a particle that ran
    no further than ``steady_length`` instead adds its kernel at the distance from x_t to its
    whole path to ``texel_steady`` (per fluid, ``texel_steady_fluid``), which every slice
    counts; with
    ``with_slope`` the gradient of the film's thickness,
    :math:`\\nabla t(x_t) = \\sum_j (m_j / \\rho_{0,j}) d_j \\nabla W_{poly6}`, with the film depth
    d_j in simulation units (``fluid_film``), so the gradient is a slope [m/m].
    With ``with_airborne``, particles off the surface (flowtex/drips.py) mark nothing but the
    path they ran on it before leaving, to where they left (which their face and barycentrics
    keep), and one that was off it at the last frame starts its trail where it is (no streak
    through the air). With ``with_volume`` (the film pass, flowtex/film.py) each particle counts
    by the share of its volume it still carries.

    The sum runs from the particles' side: texel points never move, so they are sorted into a
    dense grid of cells once, and each particle visits the cells of the box around it (tighter
    than a sphere around it) and adds itself to the texels within reach.
    """
    p = wp.tid()
    x = particle_x[p]
    # (nested ifs: a kernel's "and" reads both sides, and the phase arrays are stand-ins without drips)
    in_flight = int(0)
    was_in_flight = int(0)
    if with_airborne:
        in_flight = particle_airborne[p]
        was_in_flight = previous_airborne[p]
    if in_flight != 0:
        if with_trail:
            trail_volume[p] = 0.0
        if was_in_flight != 0 or with_trail == 0:
            return
        x = point_on_face(points, faces[particle_face[p]], particle_bary[p])
    n = face_normal[particle_face[p]]
    fluid = particle_fluid[p]
    volume = fluid_volume[fluid]
    if with_volume:
        volume = volume * float(particle_volume[p] / fluid_parcel_volume[fluid])
    v = particle_v[p]
    start = x
    steady = int(0)
    if with_trail:
        if was_in_flight == 0:
            start = previous_x[p]
        trail_start[p] = start
        trail_end[p] = x
        run = wp.length(x - start)
        # a particle that ran no further than a slice's length marks every slice alike: once, here
        if in_flight == 0 and run <= steady_length:
            steady = 1
            trail_volume[p] = 0.0
        else:
            trail_volume[p] = volume
            wp.atomic_max(trail_length_max, 0, run)
    if in_flight != 0:
        return
    if steady == 0:
        start = x
    lo = cell_of(wp.min(x, start) - wp.vec3(radius), cells.origin, cells.inv_cell, cells.dims)
    hi = cell_of(wp.max(x, start) + wp.vec3(radius), cells.origin, cells.inv_cell, cells.dims)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            # the cells k = lo..hi of one (i, j) column are consecutive, and so are their texels
            row = (i * cells.dims[1] + j) * cells.dims[2]
            for t in range(cells.cell_start[row + lo[2]], cells.cell_start[row + hi[2] + 1]):
                texel = cells.texel_x[t]
                # the path passes at least as close as its end (which is the path without a steady trail)
                r_path = distance_to_segment(texel, start, x)
                if r_path >= radius or wp.dot(n, cells.texel_normal[t]) < FACING_COS:
                    continue
                if steady:
                    w_path = volume * w_poly6(r_path, radius, poly6)
                    if per_fluid:
                        wp.atomic_add(texel_steady_fluid, t, fluid, w_path)
                    else:
                        wp.atomic_add(texel_steady, t, w_path)
                r = wp.length(texel - x)
                if r >= radius:
                    continue
                # with several fluids only the per-fluid sums are added here; their totals
                # follow in sum_fluid_shares, which saves two atomics per texel visited
                w = volume * w_poly6(r, radius, poly6)
                if per_fluid:
                    wp.atomic_add(texel_fluid_fraction, t, fluid, w)
                else:
                    wp.atomic_add(texel_fraction, t, w)
                if with_velocity:
                    wp.atomic_add(texel_velocity, t, w * v)
                if with_slope:
                    slope = grad_w_poly6(texel - x, r, radius, poly6)
                    wp.atomic_add(texel_slope, t, (volume * fluid_film[fluid]) * slope)


@wp.kernel
def gather_residue_blocks(residue_thickness: wp.array(dtype=float), texel_area: wp.array(dtype=float),
                          texel_block: wp.array(dtype=wp.int32), texel_x: wp.array(dtype=wp.vec3),
                          block_volume: wp.array(dtype=float), block_moment: wp.array(dtype=wp.vec3)):
    """The residue's volume per block of texels, V_b = sum of t_k a_k over the block's texels
    [m x area], and its first moment, sum of t_k a_k x_k."""
    k = wp.tid()
    volume = residue_thickness[k] * texel_area[k]
    if volume > 0.0:
        wp.atomic_add(block_volume, texel_block[k], volume)
        wp.atomic_add(block_moment, texel_block[k], volume * texel_x[k])


@wp.func
def add_block_slope(cells: TexelCellsArrays, volume: float, x: wp.vec3, n: wp.vec3, radius: float, poly6: float,
                    texel_slope: wp.array(dtype=wp.vec3)):
    """Adds V grad W(x_t - x) to the texels within reach of x facing as n."""
    lo = cell_of(x - wp.vec3(radius), cells.origin, cells.inv_cell, cells.dims)
    hi = cell_of(x + wp.vec3(radius), cells.origin, cells.inv_cell, cells.dims)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            row = (i * cells.dims[1] + j) * cells.dims[2]
            for t in range(cells.cell_start[row + lo[2]], cells.cell_start[row + hi[2] + 1]):
                offset = cells.texel_x[t] - x
                r = wp.length(offset)
                if r < radius and wp.dot(n, cells.texel_normal[t]) >= FACING_COS:
                    wp.atomic_add(texel_slope, t, volume * grad_w_poly6(offset, r, radius, poly6))


@wp.kernel
def splat_residue_slope(
    cells: TexelCellsArrays,
    block_volume: wp.array(dtype=float),
    block_moment: wp.array(dtype=wp.vec3),
    block_texel: wp.array(dtype=wp.int32),
    radius: float,
    poly6: float,
    meters_per_unit: float,
    laid_volume: wp.array(dtype=float),
    laid_moment: wp.array(dtype=wp.vec3),
    residue_slope: wp.array(dtype=wp.vec3),
):
    """The slope of the residue smoothed over a particle's footprint,
    :math:`\\nabla R(x_t) = \\sum_b V_b \\nabla W_{poly6}(x_t - x_b)`, the residue R(x) =
    sum_b V_b W(|x - x_b|) taken as SPH takes the fluid, each block b of texels a sample of
    volume V_b (its texels' residue thickness times area) at its centroid x_b (so a residue that
    varies linearly over a block is integrated exactly), facing as the block's middle texel; in
    3D, so the slope is the same on both sides of a UV seam, and in m/m (V_b in m x simulation
    area, W's gradient per simulation length cubed, over the metres per simulation unit).
    The sum is linear in the residue, which changes only where fluid runs: ``residue_slope``
    keeps it from frame to frame, and a block whose volume or moment changed since it was
    last laid (``laid_volume``, ``laid_moment``) takes its old term out and puts its new one in."""
    b = wp.tid()
    volume = block_volume[b]
    moment = block_moment[b]
    if volume == laid_volume[b] and wp.length_sq(moment - laid_moment[b]) == 0.0:
        return
    n = cells.texel_normal[block_texel[b]]
    if laid_volume[b] > 0.0:
        add_block_slope(cells, -laid_volume[b] / meters_per_unit, laid_moment[b] / laid_volume[b], n, radius, poly6,
                        residue_slope)
    if volume > 0.0:
        add_block_slope(cells, volume / meters_per_unit, moment / volume, n, radius, poly6, residue_slope)
    laid_volume[b] = volume
    laid_moment[b] = moment


@wp.kernel
def count_changed_blocks(block_volume: wp.array(dtype=float), block_moment: wp.array(dtype=wp.vec3),
                         laid_volume: wp.array(dtype=float), laid_moment: wp.array(dtype=wp.vec3),
                         changed: wp.array(dtype=wp.int32)):
    """How many blocks' residue changed since it was last laid into the residue's slope."""
    b = wp.tid()
    if block_volume[b] != laid_volume[b] or wp.length_sq(block_moment[b] - laid_moment[b]) > 0.0:
        wp.atomic_add(changed, 0, 1)


@wp.kernel
def add_slopes(residue_slope: wp.array(dtype=wp.vec3), texel_slope: wp.array(dtype=wp.vec3)):
    """The film's slope: the fluid's and the residue's."""
    t = wp.tid()
    texel_slope[t] = texel_slope[t] + residue_slope[t]


@wp.kernel
def splat_trail_slices(
    cells: TexelCellsArrays,
    trail_start: wp.array(dtype=wp.vec3),
    trail_end: wp.array(dtype=wp.vec3),
    trail_volume: wp.array(dtype=float),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    slice_count: int,
    first_slice: int,
    end_slice: int,
    radius: float,
    poly6: float,
    texel_slices: wp.array3d(dtype=float),
    texel_ran_over: wp.array(dtype=wp.uint8),
):
    """The fluid fraction a texel saw in each slice k = ``first_slice`` .. ``end_slice`` - 1 of the
    ``slice_count`` slices of the time from the last frame to this one, each particle on the
    straight line between where it was and where it is and slice k the k-th of as many equal
    pieces of its path: :math:`\\sum_j (m_j / \\rho_{0,j}) W_{poly6}(d_j)`, d_j the distance
    from x_t to the piece particle j ran in the slice, into ``texel_slices[t, k - first_slice, f]``
    per fluid f, and 1 into ``texel_ran_over`` of each texel it adds to. For a lone particle the
    largest over the slices is its kernel at its closest pass, exactly; where many particles
    pass, the slices (at most TRAIL_SLICE_LENGTH h of path) keep the sum near the fraction at
    any one instant.

    Each particle visits the texels around its path over these slices once. A texel at distance
    c across the path from its foot, at a along it, is d = sqrt(c^2 + g^2) from slice k's piece
    [k l, (k + 1) l] (l its length), g the gap from a to the piece (0 over it), so the pieces
    within reach are those overlapping a +- sqrt(h^2 - c^2), and W takes h^2 - d^2 straight
    from c^2 and g^2."""
    p = wp.tid()
    volume = trail_volume[p]
    if volume <= 0.0:
        return
    start = trail_start[p]
    path = trail_end[p] - start
    length = wp.length(path)
    piece = length / float(slice_count)
    direction = wp.vec3(0.0)
    if length > 0.0:
        direction = path / length
    a = start + (float(first_slice) * piece) * direction
    b = start + (float(end_slice) * piece) * direction
    n = face_normal[particle_face[p]]
    fluid = particle_fluid[p]
    radius_sq = radius * radius
    lo = cell_of(wp.min(a, b) - wp.vec3(radius), cells.origin, cells.inv_cell, cells.dims)
    hi = cell_of(wp.max(a, b) + wp.vec3(radius), cells.origin, cells.inv_cell, cells.dims)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            row = (i * cells.dims[1] + j) * cells.dims[2]
            for t in range(cells.cell_start[row + lo[2]], cells.cell_start[row + hi[2] + 1]):
                offset = cells.texel_x[t] - start
                along = wp.dot(offset, direction)
                across = offset - along * direction
                across_sq = wp.dot(across, across)
                if across_sq >= radius_sq or wp.dot(n, cells.texel_normal[t]) < FACING_COS:
                    continue
                nearest = first_slice
                farthest = end_slice - 1
                if piece > 0.0:
                    # (clamped before the cast: a piece of almost no length reaches every slice)
                    half = wp.sqrt(radius_sq - across_sq)
                    last = float(slice_count)
                    nearest = wp.max(nearest, int(wp.floor(wp.clamp((along - half) / piece, -1.0, last))))
                    farthest = wp.min(farthest, int(wp.floor(wp.clamp((along + half) / piece, -1.0, last))))
                for k in range(nearest, farthest + 1):
                    gap = wp.max(0.0, wp.max(float(k) * piece - along, along - float(k + 1) * piece))
                    q = radius_sq - across_sq - gap * gap
                    if q > 0.0:
                        wp.atomic_add(texel_slices, t, k - first_slice, fluid, volume * poly6 * q * q * q)
                        texel_ran_over[t] = wp.uint8(1)


@wp.kernel
def advance_trail_starts(particle_x: wp.array(dtype=wp.vec3), particle_airborne: wp.array(dtype=wp.int32),
                         with_airborne: int, previous_x: wp.array(dtype=wp.vec3),
                         previous_airborne: wp.array(dtype=wp.int32)):
    """The next frame's trail starts where each particle is now."""
    p = wp.tid()
    if with_airborne:
        previous_airborne[p] = particle_airborne[p]
    previous_x[p] = particle_x[p]


@wp.kernel
def sum_fluid_shares(texel_fluid_fraction: wp.array2d(dtype=float), texel_fraction: wp.array(dtype=float)):
    """Each texel's fluid fraction over all fluids (of a frame, or of a trail's slice), from the
    per-fluid sums."""
    t = wp.tid()
    fraction = float(0.0)
    for f in range(texel_fluid_fraction.shape[1]):
        fraction += texel_fluid_fraction[t, f]
    texel_fraction[t] = fraction


@dataclass(frozen=True, eq=False)
class TexelCells:
    """Covered texels sorted into a dense grid of cells about a quarter of a smoothing length wide
    (the box around a particle's disc or a slice of its path then holds few texels beyond its reach).

    Attributes:
        covered: Flat image index of each baker texel, in cell order, shape (K,), int64 (host).
        arrays: The device side, a :class:`TexelCellsArrays`: texel_x and texel_normal, the 3D
            point and face normal of each texel in the same order, shape (K,), wp.vec3;
            cell_start, the index of each cell's first texel and K at the end, shape (cells + 1,),
            int32; dims, origin, inv_cell, the grid: cells per axis, its lower corner, 1 / cell width.
    """

    covered: np.ndarray
    arrays: TexelCellsArrays

    @staticmethod
    def build(surface: Surface, texel_map: TexelMap, radius: float) -> TexelCells:
        device = surface.device
        count = len(texel_map.covered)
        texel_x = wp.zeros(count, dtype=wp.vec3, device=device)
        texel_normal = wp.zeros(count, dtype=wp.vec3, device=device)
        wp.launch(eval_texel_points, dim=count,
                  inputs=[surface.points, surface.faces, surface.face_normal, texel_map.covered,
                          texel_map.texel_face, texel_map.texel_bary],
                  outputs=[texel_x, texel_normal], device=device)
        x = texel_x.numpy().astype(np.float64)
        lower, upper = surface.bounds
        extent = np.maximum(upper - lower, 1e-12 * surface.stats.diagonal)
        cell = max(0.25 * radius, float(np.prod(extent) / MAX_TEXEL_CELLS) ** (1.0 / 3.0))
        dims = np.maximum(1, np.ceil(extent / cell).astype(np.int64) + 1)
        index = np.clip(np.floor((x - lower) / cell).astype(np.int64), 0, dims - 1)
        linear = (index[:, 0] * dims[1] + index[:, 1]) * dims[2] + index[:, 2]
        order = np.argsort(linear, kind="stable")
        cell_start = np.searchsorted(linear[order], np.arange(int(np.prod(dims)) + 1)).astype(np.int32)
        arrays = TexelCellsArrays()
        arrays.texel_x = wp.array(x[order], dtype=wp.vec3, device=device)
        arrays.texel_normal = wp.array(texel_normal.numpy()[order], dtype=wp.vec3, device=device)
        arrays.cell_start = wp.array(cell_start, dtype=wp.int32, device=device)
        arrays.dims = wp.vec3i(*dims.tolist())
        arrays.origin = wp.vec3(*lower)
        arrays.inv_cell = 1.0 / cell
        return TexelCells(covered=texel_map.covered.numpy()[order].astype(np.int64), arrays=arrays)


# The maps are composed in their own Warp module, compiled without fused multiply-adds: its
# kernels then round as numpy's element-wise maths does (flowtex/images.py), so an image is the
# same on every device. The splat keeps the default, as it has no host counterpart to match.
# Nothing differentiates the maps, so no backward pass is compiled (2.75 to 2.2 s cold on the CPU).
COMPOSE_MODULE = wp.get_module(f"{__name__}.compose")
wp.set_module_options({"fuse_fp": False, "enable_backward": False}, module=COMPOSE_MODULE)

# J^+ of a face, a 3D tangent velocity to a UV velocity
mat23 = wp.types.matrix(shape=(2, 3), dtype=wp.float32)

COVERAGE_START = wp.constant(COVERAGE_EDGE[0])
COVERAGE_WIDTH = wp.constant(COVERAGE_EDGE[1] - COVERAGE_EDGE[0])


@wp.func
def coverage(fraction: float):
    """Alpha of a fluid fraction: smoothstep from COVERAGE_EDGE[0] to COVERAGE_EDGE[1]."""
    t = wp.clamp((fraction - COVERAGE_START) / COVERAGE_WIDTH, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@wp.func
def unit_to_8bit(value: float):
    """``images.to_8bit`` of one value: [0, 1] to 0..255, rounded to nearest."""
    return wp.uint32(int(wp.clamp(value, 0.0, 1.0) * 255.0 + 0.5))


@wp.func
def encode_srgb8(srgb8_of_linear12: wp.array(dtype=wp.uint8), value: float):
    """``images.linear_to_srgb8`` of one value, through the same 12-bit table."""
    steps = float(srgb8_of_linear12.shape[0] - 1)
    return wp.uint32(srgb8_of_linear12[int(wp.clamp(value, 0.0, 1.0) * steps + 0.5)])


@wp.func
def srgba8(srgb8_of_linear12: wp.array(dtype=wp.uint8), rgb: wp.vec3, alpha8: wp.uint32):
    """Linear RGB as sRGB bytes and an 8-bit alpha in one word, R first in memory (little-endian)."""
    r = encode_srgb8(srgb8_of_linear12, rgb[0])
    g = encode_srgb8(srgb8_of_linear12, rgb[1])
    b = encode_srgb8(srgb8_of_linear12, rgb[2])
    return r | (g << wp.uint32(8)) | (b << wp.uint32(16)) | (alpha8 << wp.uint32(24))


@wp.func
def mixed_dye(fluid_fraction: wp.array2d(dtype=float), t: int, fluid_color: wp.array(dtype=wp.vec3), per_fluid: int):
    """Linear RGB of texel ``t``: the fluids' colours mixed by their shares of its fraction, or
    the one fluid's colour."""
    if per_fluid == 0:
        return fluid_color[0]
    total = float(0.0)
    for f in range(fluid_color.shape[0]):
        total += fluid_fraction[t, f]
    dye = wp.vec3(0.0)
    for f in range(fluid_color.shape[0]):
        dye += (fluid_fraction[t, f] / total) * fluid_color[f]
    return dye


@wp.func
def paint_coverage(fraction: float, residue_wet: wp.array(dtype=float), with_film: int, t: int):
    """How much paint covers texel ``t`` now, the colour maps' alpha: the coverage of the fluid
    standing there, and with a film (flowtex/film.py) at least the opacity of the wet residue
    the fluid left, which is paint lying on the surface as much as the fluid is (a running
    parcel thins as it lays its film, so its own fraction alone leaves holes and specks where
    the film is continuous); dried residue and absorbed fluid are the stain's alone."""
    alpha = coverage(fraction)
    if with_film:
        alpha = wp.max(alpha, residue_wet[t])
    return alpha


@wp.func
def wet_dye(texel_fluid_fraction: wp.array2d(dtype=float), texel_fraction: wp.array(dtype=float),
            fluid_color: wp.array(dtype=wp.vec3), per_fluid: int, residue_fluid: wp.array(dtype=wp.int32),
            with_film: int, t: int):
    """Linear RGB of the paint on texel ``t``: the standing fluids' mixed dye where they cover
    it, else the colour of the fluid that left the residue (with a film; the first fluid's without)."""
    if texel_fraction[t] > COVERAGE_START:
        return mixed_dye(texel_fluid_fraction, t, fluid_color, per_fluid)
    if with_film:
        return fluid_color[residue_fluid[t]]
    return fluid_color[0]


@wp.kernel(module=COMPOSE_MODULE)
def remember_dye(
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    fluid_color: wp.array(dtype=wp.vec3),
    residue_wet: wp.array(dtype=float),
    residue_fluid: wp.array(dtype=wp.int32),
    with_film: int,
    srgb8_of_linear12: wp.array(dtype=wp.uint8),
    texel_dye8: wp.array(dtype=wp.uint32),
):
    """The dye of the last frame that covered each texel with paint (:func:`paint_coverage`),
    as sRGB bytes with alpha 0: the colour map keeps it under zero alpha once the paint has
    gone, so filtering blends towards the dye rather than black."""
    t = wp.tid()
    if texel_fraction[t] > COVERAGE_START or paint_coverage(texel_fraction[t], residue_wet, with_film, t) > 0.0:
        dye = wet_dye(texel_fluid_fraction, texel_fraction, fluid_color, 1, residue_fluid, with_film, t)
        texel_dye8[t] = srgba8(srgb8_of_linear12, dye, wp.uint32(0))


@wp.func
def lay_stain(
    t: int,
    fraction: float,
    texel_slice_fluid: wp.array2d(dtype=float),
    fluid_color: wp.array(dtype=wp.vec3),
    per_fluid: int,
    stain: wp.array(dtype=wp.vec4),
    stain_passage: wp.array2d(dtype=float),
):
    """Stain of texel ``t``, linear RGB and alpha, after one slice of a trail
    (:func:`splat_trail_slices`) in which it saw the fluid fraction ``fraction``: fluid passing over a texel lays its dye over the colour
    the texel had, as far as it covers it, and alpha keeps its maximum. Each fluid f covers
    a_f = a phi_f / phi of the texel (a the slice's coverage, phi_f / phi the fluid's share) and
    lays only what it covers beyond the most it covered since the passage began, A_f
    (``stain_passage``; a passage lasts while slices follow each other with the fraction above
    the coverage's start): rgb <- rgb (1 - sum_f b_f) + sum_f b_f dye_f with the layer
    b_f = (a_f - A_f) / (1 - A_f) where a_f > A_f (over a layer of the dye covering A_f, it makes
    the dye cover a_f), then A_f <- a_f. Fluid that takes several slices or frames to pass a
    texel lays its dye once, at its strongest, not once a frame (which left a bead at every
    frame's junction along a trail), while another fluid coming over it lays its own. The first
    dye a texel gets is its colour (there is no colour under it to blend with, and a blend with
    the zero it starts at would darken faint marks towards black); one fluid's stain is its dye."""
    if fraction > COVERAGE_START:
        blend = coverage(fraction)
        old = stain[t]
        rgb = fluid_color[0]
        if per_fluid:
            laid = float(0.0)
            paint = wp.vec3(0.0)
            for f in range(fluid_color.shape[0]):
                cover = blend * texel_slice_fluid[t, f] / fraction
                reach = stain_passage[t, f]
                if cover > reach:
                    layer = (cover - reach) / (1.0 - reach)
                    paint += layer * fluid_color[f]
                    laid += layer
                    stain_passage[t, f] = cover
            if laid > 1.0:
                paint = paint / laid
                laid = 1.0
            rgb = wp.vec3(old[0], old[1], old[2])
            if old[3] <= 0.0 and laid > 0.0:
                rgb = paint / laid
            elif laid > 0.0:
                rgb = rgb * (1.0 - laid) + paint
        stain[t] = wp.vec4(rgb[0], rgb[1], rgb[2], wp.max(old[3], blend))
    elif per_fluid:
        for f in range(fluid_color.shape[0]):
            stain_passage[t, f] = 0.0


@wp.kernel(module=COMPOSE_MODULE)
def take_trail_slices(
    texel_slices: wp.array3d(dtype=float),
    slice_count: int,
    texel_ran_over: wp.array(dtype=wp.uint8),
    texel_steady: wp.array(dtype=float),
    texel_steady_fluid: wp.array2d(dtype=float),
    fluid_color: wp.array(dtype=wp.vec3),
    per_fluid: int,
    with_stain: int,
    texel_slice_fluid: wp.array2d(dtype=float),
    texel_trail: wp.array(dtype=float),
    stain: wp.array(dtype=wp.vec4),
    stain_passage: wp.array2d(dtype=float),
):
    """The first ``slice_count`` slices of the trail (``texel_slices``, per texel, slice and
    fluid) taken in, in time order: for each, the trail, the most fluid a texel saw since the
    last frame, takes the slice's fraction (the particles that ran in it and those that held
    steady, summed over the fluids, each fluid's in ``texel_slice_fluid`` with several) where it
    is more, the stain is laid (:func:`lay_stain`), and the slice's sums are cleared for the
    next (``texel_slice_fluid`` is the first slice's place, taken in already, cleared after the
    last). A texel no running particle marked in these slices (``texel_ran_over`` 0) sees the
    steady particles' fraction in each, and taking the same fraction again changes nothing (the
    trail and alpha keep their maximum, each fluid lays only what it covers beyond the most it
    covered in the passage), so it takes one."""
    t = wp.tid()
    takes = int(1)
    if texel_ran_over[t] != wp.uint8(0):
        takes = slice_count
        texel_ran_over[t] = wp.uint8(0)
    for k in range(takes):
        fraction = float(0.0)
        if per_fluid:
            for f in range(texel_slices.shape[2]):
                share = texel_slices[t, k, f] + texel_steady_fluid[t, f]
                texel_slices[t, k, f] = 0.0
                texel_slice_fluid[t, f] = share
                fraction += share
        else:
            fraction = texel_slices[t, k, 0] + texel_steady[t]
            texel_slices[t, k, 0] = 0.0
        texel_trail[t] = wp.max(texel_trail[t], fraction)
        if with_stain:
            lay_stain(t, fraction, texel_slice_fluid, fluid_color, per_fluid, stain, stain_passage)
    if per_fluid:
        for f in range(texel_slices.shape[2]):
            texel_slice_fluid[t, f] = 0.0


@wp.kernel(module=COMPOSE_MODULE)
def dry_wetness(texel_trail: wp.array(dtype=float), decay: float, wetness: wp.array(dtype=float)):
    """Wetness w <- max(w exp(-frame_dt / dry_time), coverage of the fluid's path this frame)."""
    t = wp.tid()
    w = wetness[t] * decay
    trail = texel_trail[t]
    if trail > COVERAGE_START:
        w = wp.max(w, coverage(trail))
    wetness[t] = w


# The image kernels run one thread per image texel, which shows the baker texel image_source
# names (itself, or the island texel its padding copies) or, at -1, the map's background.


@wp.kernel(module=COMPOSE_MODULE)
def compose_color_image(
    image_source: wp.array(dtype=wp.int32),
    texel_fraction: wp.array(dtype=float),
    texel_dye8: wp.array(dtype=wp.uint32),
    per_fluid: int,
    residue_wet: wp.array(dtype=float),
    with_film: int,
    clear: wp.uint32,
    image: wp.array(dtype=wp.uint32),
):
    """Colour map, RGBA: the dye in sRGB, alpha the paint's coverage (:func:`paint_coverage`); one
    fluid's dye, and the background beyond the padding, are ``clear``: the first fluid's colour
    with zero alpha."""
    i = wp.tid()
    s = image_source[i]
    value = clear
    if s >= 0:
        if per_fluid:
            value = texel_dye8[s]
        value = value | (unit_to_8bit(paint_coverage(texel_fraction[s], residue_wet, with_film, s)) << wp.uint32(24))
    image[i] = value


@wp.kernel(module=COMPOSE_MODULE)
def compose_stain_image(
    image_source: wp.array(dtype=wp.int32),
    stain: wp.array(dtype=wp.vec4),
    clear: wp.uint32,
    srgb8_of_linear12: wp.array(dtype=wp.uint8),
    image: wp.array(dtype=wp.uint32),
):
    """Stain map, RGBA in sRGB; texels no fluid has reached (alpha 0) show ``clear``, as the
    colour map does."""
    i = wp.tid()
    s = image_source[i]
    value = clear
    if s >= 0:
        texel = stain[s]
        if texel[3] > 0.0:
            value = srgba8(srgb8_of_linear12, wp.vec3(texel[0], texel[1], texel[2]), unit_to_8bit(texel[3]))
    image[i] = value


@wp.kernel(module=COMPOSE_MODULE)
def compose_wetness_image(image_source: wp.array(dtype=wp.int32), wetness: wp.array(dtype=float),
                          image: wp.array(dtype=wp.uint8)):
    """Wetness map, greyscale, 0 beyond the padding."""
    i = wp.tid()
    s = image_source[i]
    value = wp.uint32(0)
    if s >= 0:
        value = unit_to_8bit(wetness[s])
    image[i] = wp.uint8(value)


@wp.kernel(module=COMPOSE_MODULE)
def compose_mask_images(
    image_source: wp.array(dtype=wp.int32),
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    per_fluid: int,
    images: wp.array2d(dtype=wp.uint8),
):
    """One greyscale map per fluid f, the coverage of its own fraction where the fluid as a whole
    covers the texel; thread (f, i)."""
    f, i = wp.tid()
    s = image_source[i]
    value = wp.uint32(0)
    if s >= 0:
        fraction = texel_fraction[s]
        if fraction > COVERAGE_START:
            if per_fluid:
                fraction = texel_fluid_fraction[s, f]
            value = unit_to_8bit(coverage(fraction))
    images[f, i] = wp.uint8(value)


@wp.kernel(module=COMPOSE_MODULE)
def compose_flow_image(
    image_source: wp.array(dtype=wp.int32),
    texel_fraction: wp.array(dtype=float),
    texel_velocity: wp.array(dtype=wp.vec3),
    texel_face: wp.array(dtype=wp.int32),
    face_uv_of_velocity: wp.array(dtype=mat23),
    speed_reference: float,
    image: wp.array2d(dtype=wp.uint8),
):
    """Flow map, RGB: the fluid's mean velocity v = sum(w v_j) / phi taken to UV by the face's
    J^+ = G^-1 J^T; RG = 0.5 + 0.5 direction min(1, |v| / speed_reference), B = 0; RG = 0.5
    (still) where there is no fluid."""
    i = wp.tid()
    s = image_source[i]
    rg = wp.vec2(0.5, 0.5)
    if s >= 0:
        fraction = texel_fraction[s]
        if fraction > COVERAGE_START:
            velocity = texel_velocity[s] / fraction
            uv_velocity = face_uv_of_velocity[texel_face[s]] * velocity
            strength = wp.clamp(wp.length(velocity) / speed_reference, 0.0, 1.0)
            direction = uv_velocity / wp.max(wp.length(uv_velocity), 1e-20)
            rg = wp.vec2(0.5) + 0.5 * direction * strength
    image[i, 0] = wp.uint8(unit_to_8bit(rg[0]))
    image[i, 1] = wp.uint8(unit_to_8bit(rg[1]))
    image[i, 2] = wp.uint8(0)


@wp.kernel(module=COMPOSE_MODULE)
def compose_composite_image(
    image_source: wp.array(dtype=wp.int32),
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    fluid_color: wp.array(dtype=wp.vec3),
    per_fluid: int,
    residue_wet: wp.array(dtype=float),
    residue_fluid: wp.array(dtype=wp.int32),
    with_film: int,
    base_color: wp.array(dtype=wp.vec3),
    base_color8: wp.array(dtype=wp.uint32),
    srgb8_of_linear12: wp.array(dtype=wp.uint8),
    image: wp.array2d(dtype=wp.uint8),
):
    """Composite map, RGB in sRGB: the paint (:func:`wet_dye`) over the asset's base colour
    (linear, and as sRGB bytes where no paint is), mixed in linear light by the paint's coverage
    a (:func:`paint_coverage`), dye a + base (1 - a); black beyond the padding."""
    i = wp.tid()
    s = image_source[i]
    rgb = wp.uint32(0)
    if s >= 0:
        alpha = paint_coverage(texel_fraction[s], residue_wet, with_film, s)
        if alpha > 0.0:
            dye = wet_dye(texel_fluid_fraction, texel_fraction, fluid_color, per_fluid, residue_fluid, with_film, s)
            rgb = srgba8(srgb8_of_linear12, dye * alpha + base_color[s] * (1.0 - alpha), wp.uint32(0))
        else:
            rgb = base_color8[s]
    image[i, 0] = wp.uint8(rgb & wp.uint32(255))
    image[i, 1] = wp.uint8((rgb >> wp.uint32(8)) & wp.uint32(255))
    image[i, 2] = wp.uint8((rgb >> wp.uint32(16)) & wp.uint32(255))


@wp.func
def film_thickness(texel_fraction: wp.array(dtype=float), texel_fluid_fraction: wp.array2d(dtype=float),
                   fluid_film_m: wp.array(dtype=float), per_fluid: int, residue_m: wp.array(dtype=float),
                   with_residue: int, t: int):
    """Thickness of texel ``t``'s film [m]: the fluid's, sum_f d_f phi_f, plus the residue's."""
    fluid = fluid_film_m[0] * texel_fraction[t]
    if per_fluid:
        fluid = float(0.0)
        for f in range(fluid_film_m.shape[0]):
            fluid += fluid_film_m[f] * texel_fluid_fraction[t, f]
    residue = float(0.0)
    if with_residue:
        residue = residue_m[t]
    return fluid + residue


@wp.kernel(module=COMPOSE_MODULE)
def compose_thickness_image(
    image_source: wp.array(dtype=wp.int32),
    texel_fraction: wp.array(dtype=float),
    texel_fluid_fraction: wp.array2d(dtype=float),
    fluid_film_m: wp.array(dtype=float),
    per_fluid: int,
    residue_m: wp.array(dtype=float),
    with_residue: int,
    scale: float,
    image: wp.array(dtype=float),
):
    """Thickness map: the film's thickness times ``scale`` (1 for the thickness map [m], 1 /
    height_scale for the height map, which a PNG clips at 1 and an EXR keeps); 0 beyond the padding."""
    i = wp.tid()
    s = image_source[i]
    value = float(0.0)
    if s >= 0:
        value = scale * film_thickness(texel_fraction, texel_fluid_fraction, fluid_film_m, per_fluid, residue_m,
                                       with_residue, s)
    image[i] = value


@wp.func
def interpolate_corners(corner_values: wp.array2d(dtype=wp.vec3), face: int, bary: wp.vec3):
    """The vectors at a face's three corners, interpolated at barycentrics ``bary``."""
    return bary[0] * corner_values[face, 0] + bary[1] * corner_values[face, 1] + bary[2] * corner_values[face, 2]


@wp.kernel(module=COMPOSE_MODULE)
def compose_normal_image(
    image_source: wp.array(dtype=wp.int32),
    texel_slope: wp.array(dtype=wp.vec3),
    texel_face: wp.array(dtype=wp.int32),
    texel_bary: wp.array(dtype=wp.vec3),
    corner_tangent: wp.array2d(dtype=wp.vec3),
    corner_normal: wp.array2d(dtype=wp.vec3),
    face_sign: wp.array(dtype=float),
    green_sign: float,
    image: wp.array(dtype=wp.vec3),
):
    """Normal map, RGB = 0.5 + 0.5 x: the normal n = normalize(N - g) of the surface displaced
    by the film (g = grad t less its part along N, the slope in the tangent plane), in the
    texel's interpolated tangent frame: x = normalize([T B N]^-1 n) with T, N interpolated from
    the corners unnormalised and B = sign N x T (MikkTSpace's decoding, inverted); green times
    ``green_sign`` (-1 for DirectX). Flat, (0.5, 0.5, 1), where no fluid is and beyond the padding."""
    i = wp.tid()
    s = image_source[i]
    x = wp.vec3(0.0, 0.0, 1.0)
    # without fluid n = N, whose coordinates in [T B N] are exactly (0, 0, 1): most texels skip the inverse
    if s >= 0 and wp.length_sq(texel_slope[s]) > 0.0:
        f = texel_face[s]
        w = texel_bary[s]
        tangent = interpolate_corners(corner_tangent, f, w)
        normal = interpolate_corners(corner_normal, f, w)
        bitangent = face_sign[f] * wp.cross(normal, tangent)
        frame = wp.matrix_from_cols(tangent, bitangent, normal)
        unit_normal = wp.normalize(normal)
        slope = texel_slope[s]
        slope = slope - wp.dot(slope, unit_normal) * unit_normal
        if wp.abs(wp.determinant(frame)) > 1.0e-12:
            x = wp.normalize(wp.inverse(frame) * wp.normalize(unit_normal - slope))
    image[i] = wp.vec3(0.5 + 0.5 * x[0], 0.5 + 0.5 * green_sign * x[1], 0.5 + 0.5 * x[2])


@wp.kernel(module=COMPOSE_MODULE)
def compose_roughness_image(image_source: wp.array(dtype=wp.int32), wetness: wp.array(dtype=float),
                            base_roughness: float, wet_roughness: float, image: wp.array(dtype=float)):
    """Roughness map: r = base (1 - w) + wet w with w the wetness; ``base`` beyond the padding."""
    i = wp.tid()
    s = image_source[i]
    wet = float(0.0)
    if s >= 0:
        wet = wetness[s]
    image[i] = base_roughness * (1.0 - wet) + wet_roughness * wet


@dataclass(frozen=True)
class ImageSlot:
    """Where one map's images lie in a frame's image buffer: ``offset`` [bytes], ``shape`` of the
    map's images as numpy sees them ((H, W), (H, W, C), or (fluids, H, W) for masks), and the
    ``dtype`` of their values (uint8, or float32 for the maps stored as "unit" or "metres")."""

    offset: int
    shape: tuple[int, ...]
    dtype: type = np.uint8

    @property
    def size(self) -> int:
        """Bytes the slot holds."""
        return math.prod(self.shape) * np.dtype(self.dtype).itemsize


def image_slots(maps: tuple[str, ...], width: int, height: int, fluid_count: int) -> dict[str, ImageSlot]:
    """One buffer holds a frame's images, so one copy brings them to the host; each map's slot
    starts on a 16-byte boundary, so 32-bit texels stay aligned."""
    shapes = {"color": (height, width, 4), "stain": (height, width, 4), "wetness": (height, width),
              "mask": (fluid_count, height, width), "flow": (height, width, 3), "composite": (height, width, 3),
              "thickness": (height, width), "height": (height, width), "normal": (height, width, 3),
              "roughness": (height, width)}
    slots, offset = {}, 0
    for name in maps:
        dtype = np.uint8 if MAP_ENCODINGS[name][0].endswith("8") else np.float32
        slots[name] = ImageSlot(offset, shapes[name], dtype)
        offset += -(-slots[name].size // 16) * 16
    return slots


class Baker:
    """Turns particle states into texture maps on one UV layout, on the surface's device.

    Args:
        surface: The surface the particles walk on.
        particles: The particles' constants.
        texel_map: Which face and point each texel shows.
        scene: Which maps to make, the fluids' colours and the frame rate.
        mesh: The mesh, for its base textures (map "composite") and normals (map "normal").

    Attributes (device arrays over the K covered texels, in the baker's cell order, unless said):
        image_source: Baker texel each image texel shows, -1 beyond the padding, shape (H * W,), int32.
        stain: Linear RGB and alpha left by the fluid so far, shape (K,), wp.vec4; None without "stain".
        wetness: Shape (K,), float32; None without "wetness".
        texel_dye8: The dye the colour map shows under zero alpha, sRGB bytes in a word, shape (K,),
            uint32, with several fluids and "color"; a one-element stand-in otherwise.
        residue_thickness: The residue's film [m], shape (K,), float32, which the thickness and
            height maps add to the fluid's; None where the scene has no film pass (flowtex/film.py,
            whose :class:`~flowtex.film.FilmMaps` fills it each gather; the normal map adds its
            slope, see :func:`splat_residue_slope`).
        film: The film's maps (residue, its wetness and the stain it leaves), or None.
        height_scale: The thickness [m] that height 1 stands for.
        map_files: How each map is written (format, depth, metadata), by map name.
        image_slots, image_bytes: Where each map lies in a frame's image buffer, and its size [bytes]
            (``frame_buffer`` makes one).
    """

    def __init__(self, surface: Surface, particles: ParticleModel, texel_map: TexelMap, scene: Scene,
                 mesh: MeshData):
        self.surface = surface
        self.particles = particles
        self.texel_map = texel_map
        # the texel map stacks these tiles when set (flowtex/udim.py); the writer gets one file per tile
        self.udim = mesh.udim
        self.maps = tuple(scene.maps)
        self.frame_dt = 1.0 / scene.fps
        self.dry_time = scene.dry_time
        self.fluid_names = [f.name for f in scene.fluids]
        self.device = device = surface.device
        self.texel_count = len(texel_map.covered)
        self.radius = particles.smoothing_length
        self.cells = TexelCells.build(surface, texel_map, self.radius)
        self.texel_x, self.texel_normal = self.cells.arrays.texel_x, self.cells.arrays.texel_normal
        # the baker's texels are in cell order; each image texel shows the covered texel it pads
        # from, or the map's background (-1) beyond the padding
        covered = self.cells.covered
        position = np.full(texel_map.width * texel_map.height, -1, dtype=np.int32)
        position[covered] = np.arange(self.texel_count, dtype=np.int32)
        source = texel_map.pad_source
        self.image_source = wp.array(np.where(source >= 0, position[np.maximum(source, 0)], -1).astype(np.int32),
                                     dtype=wp.int32, device=device)

        self._poly6 = poly6_constant(self.radius)
        self.per_fluid = particles.fluid_count > 1
        self.with_velocity = "flow" in self.maps
        self.with_trail = bool({"stain", "wetness", "roughness"} & set(self.maps))
        self.with_slope = "normal" in self.maps
        fluid_color = particles.fluid_color_linear.astype(np.float32)
        self.fluid_color = wp.array(fluid_color, dtype=wp.vec3, device=device)
        self.srgb8_of_linear12 = wp.array(SRGB8_OF_LINEAR12, dtype=wp.uint8, device=device)
        self.fluid_volume = wp.array(particles.host_fluid.mass / particles.host_fluid.rest_density,
                                     dtype=wp.float32, device=device)
        film_m = np.array([f.film_thickness for f in scene.fluids], dtype=np.float64)
        self.fluid_film_m = wp.array(film_m, dtype=wp.float32, device=device)
        # the depth in simulation units, so that the slope sum_j A_j d_j grad W comes out in m/m
        self.fluid_film = wp.array(film_m / particles.meters_per_simulation_unit, dtype=wp.float32, device=device)
        self.residue_thickness: wp.array | None = None
        self.film = None
        self._no_volume = wp.ones(1, dtype=wp.float64, device=device)
        self.height_scale = HEIGHT_SCALE_PER_FILM * float(film_m.max())
        self.base_roughness = scene.base_roughness
        self.green_sign = -1.0 if scene.normal_convention == "directx" else 1.0
        self.map_files = {name: self._map_file(name, scene) for name in self.maps}

        def per_texel(wanted: bool, dtype, columns: int = 0) -> wp.array:
            # a one-element stand-in where the map that needs the buffer was not asked for
            shape = (self.texel_count, columns) if columns else self.texel_count
            return wp.zeros(shape if wanted else ((1, 1) if columns else 1), dtype=dtype, device=device)

        fluids = particles.fluid_count
        self.texel_fraction = per_texel(True, wp.float32)
        self.texel_fluid_fraction = per_texel(self.per_fluid, wp.float32, fluids)
        self.texel_velocity = per_texel(self.with_velocity, wp.vec3)
        self.texel_trail = per_texel(self.with_trail, wp.float32)
        # each fluid's fraction in as many slices of the trail as are swept at once (see
        # _sweep_trail), and with several fluids the one being taken in, in the first's place
        self.slices_at_once = trail_slices_at_once(self.texel_count, fluids) if self.with_trail else 1
        self.texel_slices = wp.zeros((self.texel_count, self.slices_at_once, fluids) if self.with_trail else (1, 1, 1),
                                     dtype=wp.float32, device=device)
        self.texel_slice_fluid = self.texel_slices[:, 0, :] if self.per_fluid else per_texel(False, wp.float32, fluids)
        self.texel_ran_over = per_texel(self.with_trail, wp.uint8)
        self.texel_steady = per_texel(self.with_trail and not self.per_fluid, wp.float32)
        self.texel_steady_fluid = per_texel(self.with_trail and self.per_fluid, wp.float32, fluids)
        self.texel_slope = per_texel(self.with_slope, wp.vec3)
        # where each particle was at the last bake; the first bake sees no motion
        self.previous_x = wp.zeros(particles.particle_count if self.with_trail else 1, dtype=wp.vec3, device=device)
        # each particle's piece of path this frame, and its volume (0: it marks nothing), see gather
        self.trail_start = wp.zeros_like(self.previous_x)
        self.trail_end = wp.zeros_like(self.previous_x)
        self.trail_volume = wp.zeros(len(self.previous_x), dtype=wp.float32, device=device)
        self.trail_length_max = wp.zeros(1, dtype=wp.float32, device=device)
        # each particle's phase at the last bake, where the scene drips (see gather)
        self.previous_airborne: wp.array | None = None
        self._first_bake = True
        # stands in for the particles' phases where the scene cannot drip (all on the surface)
        self._on_surface = wp.zeros(1, dtype=wp.int32, device=device)

        # what the maps carry from frame to frame, on the device; None where not asked for
        self.clear = int(srgb_words(fluid_color[:1])[0])
        self.texel_dye8 = wp.full(self.texel_count if "color" in self.maps and self.per_fluid else 1,
                                  value=self.clear, dtype=wp.uint32, device=device)
        self.stain = per_texel(True, wp.vec4) if "stain" in self.maps else None
        # the most each fluid covered each texel since its passage began (see lay_stain)
        self.stain_passage = per_texel(self.per_fluid, wp.float32, fluids) if "stain" in self.maps else None
        self._no_stain = wp.zeros(1, dtype=wp.vec4, device=device)
        self._no_stain_opacity = wp.zeros(1, dtype=wp.float32, device=device)
        self._no_residue_fluid = wp.zeros(1, dtype=wp.int32, device=device)
        self.wetness = per_texel(True, wp.float32) if {"wetness", "roughness"} & set(self.maps) else None

        # static inputs of single maps
        self.texel_face = self.face_uv_of_velocity = self.texel_bary = None
        if self.with_velocity or self.with_slope:
            self.texel_face = wp.array(texel_map.texel_face.numpy()[covered], dtype=wp.int32, device=device)
        if self.with_velocity:
            self.face_uv_of_velocity = wp.array(self._flow_frames(), dtype=mat23, device=device)
        self.corner_tangent = self.corner_normal = self.face_sign = None
        if self.with_slope:
            self.texel_bary = wp.array(texel_map.texel_bary.numpy()[covered], dtype=wp.vec3, device=device)
            normals = corner_normals(mesh.points, mesh.faces)
            tangents, signs = corner_tangent_frames(mesh.points, mesh.faces, mesh.face_uvs, normals)
            self.corner_tangent = wp.array(tangents, dtype=wp.vec3, device=device)
            self.corner_normal = wp.array(normals, dtype=wp.vec3, device=device)
            self.face_sign = wp.array(signs, dtype=wp.float32, device=device)
        self.base_color = self.base_color8 = None
        if "composite" in self.maps:
            base_color = _base_colors(mesh, texel_map, covered)
            self.base_color = wp.array(base_color, dtype=wp.vec3, device=device)
            self.base_color8 = wp.array(srgb_words(base_color), dtype=wp.uint32, device=device)
        self.speed_reference = particles.terminal_speed
        # the surface area behind each texel, to integrate each fluid's dye over the surface
        self.texel_area = texel_surface_area(texel_map, mesh.face_uvs, surface.host_face_area)[covered]
        self.dye_at_start: np.ndarray | None = None
        # (imported here: the film's stain kernel reads this module's colour encoding)
        from flowtex.film import FilmMaps

        if scene.uses_film():
            self.film = FilmMaps(particles, scene, covered, self.texel_area * particles.meters_per_simulation_unit**2)
            self.residue_thickness = self.film.residue_thickness
        # the residue's samples for the normal map's slope (see splat_residue_slope)
        self.residue_blocks = None
        if self.film is not None and self.with_slope:
            self.residue_blocks = self._residue_blocks(covered, texel_map.width)
            self._changed_blocks = wp.zeros(1, dtype=wp.int32, device=device)

        self.image_slots = image_slots(self.maps, texel_map.width, texel_map.height, fluids)
        last = self.image_slots[self.maps[-1]]
        self.image_bytes = last.offset + last.size
        self._device_buffer: wp.array | None = None
        self.passes = ["gather"] + [m for m in self.maps if m != "color"]

    def _residue_blocks(self, covered: np.ndarray, width: int) -> tuple[wp.array, ...]:
        """Square blocks of texels of the image, each a sample of the residue's volume:
        (texel_block, the block of each baker texel, shape (K,); block_texel, the covered texel
        nearest each block's covered texels' centre, whose normal the block faces by, shape (B,);
        the texel areas [simulation units^2], shape (K,); the blocks' volumes and moments, and
        those last laid into the residue's slope, shape (B,); the residue's slope, shape (K,)),
        on the device."""
        side = max(1, int(RESIDUE_BLOCK_LENGTH * self.radius / np.median(np.sqrt(self.texel_area))))
        row, col = np.divmod(covered, width)
        _, block = np.unique((row // side) * (width // side + 1) + col // side, return_inverse=True)
        counts = np.bincount(block)
        centre_row, centre_col = np.bincount(block, row) / counts, np.bincount(block, col) / counts
        away = (row - centre_row[block]) ** 2 + (col - centre_col[block]) ** 2
        nearest = np.lexsort((away, block))
        first = nearest[np.searchsorted(block[nearest], np.arange(len(counts)))]
        device = self.device
        return (wp.array(block.astype(np.int32), dtype=wp.int32, device=device),
                wp.array(first.astype(np.int32), dtype=wp.int32, device=device),
                wp.array(self.texel_area.astype(np.float32), dtype=wp.float32, device=device),
                wp.zeros(len(first), dtype=wp.float32, device=device), wp.zeros(len(first), dtype=wp.vec3, device=device),
                wp.zeros(len(first), dtype=wp.float32, device=device), wp.zeros(len(first), dtype=wp.vec3, device=device),
                wp.zeros(self.texel_count, dtype=wp.vec3, device=device))

    def _add_residue_slope(self) -> None:
        """Adds the residue's slope, smoothed over the footprint, to the fluid's (see
        :func:`splat_residue_slope`)."""
        (texel_block, block_texel, texel_area, block_volume, block_moment, laid_volume, laid_moment,
         residue_slope) = self.residue_blocks
        block_volume.zero_()
        block_moment.zero_()
        wp.launch(gather_residue_blocks, dim=self.texel_count,
                  inputs=[self.residue_thickness, texel_area, texel_block, self.texel_x],
                  outputs=[block_volume, block_moment], device=self.device)
        # where most blocks changed, laying them afresh costs half of taking each old term out
        changed = self._changed_blocks
        changed.zero_()
        wp.launch(count_changed_blocks, dim=len(block_texel),
                  inputs=[block_volume, block_moment, laid_volume, laid_moment], outputs=[changed], device=self.device)
        if 2 * int(changed.numpy()[0]) > len(block_texel):
            residue_slope.zero_()
            laid_volume.zero_()
            laid_moment.zero_()
        wp.launch(splat_residue_slope, dim=len(block_texel),
                  inputs=[self.cells.arrays, block_volume, block_moment, block_texel, self.radius, self._poly6,
                          float(self.particles.meters_per_simulation_unit)],
                  outputs=[laid_volume, laid_moment, residue_slope], device=self.device)
        wp.launch(add_slopes, dim=self.texel_count, inputs=[residue_slope], outputs=[self.texel_slope],
                  device=self.device)

    def checkpoint(self) -> dict[str, np.ndarray]:
        """What the next frames' maps depend on (stain and the passage under way, wetness, the dye
        under the colour map, the particles' last positions, the first frame's dye), as host arrays."""
        arrays = {"previous_x": self.previous_x.numpy(), "first_bake": np.array(self._first_bake)}
        for name in ("texel_dye8", "stain", "stain_passage", "wetness", "previous_airborne"):
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name).numpy()
        if self.dye_at_start is not None:
            arrays["dye_at_start"] = self.dye_at_start
        return arrays

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        self.previous_x.assign(arrays["previous_x"])
        if "previous_airborne" in arrays:
            self.previous_airborne = wp.array(arrays["previous_airborne"], dtype=wp.int32, device=self.device)
        self._first_bake = bool(arrays["first_bake"])
        for name in ("texel_dye8", "stain", "stain_passage", "wetness"):
            if getattr(self, name) is not None:
                getattr(self, name).assign(arrays[name])
        if "dye_at_start" in arrays:
            self.dye_at_start = arrays["dye_at_start"].copy()

    def gather(self, state: State) -> None:
        """Sums the particles of ``state`` at every covered texel (on the device), sweeps the
        trail and lays the stain.

        The trail is the most fluid a texel saw since the last frame: the largest fluid fraction
        over slices of the time between the frames (each particle on the straight line between
        where it was and where it is, :func:`splat_trail_slices`), in which the longest path runs
        at most TRAIL_SLICE_LENGTH h. The stain is laid slice by slice, in time order
        (:func:`lay_stain`). A sum of each particle's own closest pass over the whole frame
        instead counts every particle that passed in the frame, about phi (1 + run / h), and the
        dye laid once a frame depends on where the frame's boundaries fall: both left marks a
        frame's run apart wherever a sheet of fluid ran (the chevrons of two_paints on the UV
        sphere)."""
        if self.film is not None and state.texel_film is None:
            raise FlowtexError("baker: the scene leaves a film but the state has none; build the state's "
                               "Simulation first (it attaches the film's arrays)")
        device = self.device
        # (the trail's slices need no clearing: each is cleared as it is taken in)
        for accumulator in (self.texel_fraction, self.texel_fluid_fraction, self.texel_velocity, self.texel_trail,
                            self.texel_slope, self.texel_steady, self.texel_steady_fluid, self.trail_length_max):
            accumulator.zero_()
        if self.with_trail and self._first_bake:
            self.previous_x.assign(state.particle_x)
        self._first_bake = False
        with_airborne = state.particle_airborne is not None
        if with_airborne and self.previous_airborne is None:
            self.previous_airborne = wp.clone(state.particle_airborne)
        airborne = state.particle_airborne if with_airborne else self._on_surface
        previous_airborne = self.previous_airborne if with_airborne else self._on_surface
        wp.launch(
            splat_particles_to_texels,
            dim=self.particles.particle_count,
            inputs=[self.cells.arrays, state.particle_x, self.previous_x, state.particle_v,
                    airborne, previous_airborne, int(with_airborne), state.particle_face, state.particle_bary,
                    self.particles.particle_fluid, self.surface.points, self.surface.faces, self.surface.face_normal,
                    self.fluid_volume, self.fluid_film, *self._volume_inputs(state), self.radius, self._poly6, int(self.per_fluid),
                    int(self.with_velocity), int(self.with_trail), int(self.with_slope), TRAIL_SLICE_LENGTH * self.radius],
            outputs=[self.texel_fraction, self.texel_fluid_fraction, self.texel_velocity, self.texel_slope,
                     self.trail_start, self.trail_end, self.trail_volume, self.trail_length_max, self.texel_steady,
                     self.texel_steady_fluid],
            device=device,
        )
        if self.film is not None:
            self.film.gather(state)
        if self.residue_blocks is not None:
            self._add_residue_slope()
        if self.per_fluid:
            wp.launch(sum_fluid_shares, dim=self.texel_count, inputs=[self.texel_fluid_fraction],
                      outputs=[self.texel_fraction], device=device)
        if self.with_trail:
            self._sweep_trail(state)
            wp.launch(advance_trail_starts, dim=self.particles.particle_count,
                      inputs=[state.particle_x, airborne, int(with_airborne)],
                      outputs=[self.previous_x, previous_airborne], device=device)

    def _sweep_trail(self, state: State) -> None:
        """The trail over the slices of the time since the last frame, and the stain laid slice
        by slice (see :meth:`gather`), ``slices_at_once`` slices a launch: each particle's path
        over them is walked once, and each texel takes them in one after the other."""
        longest = float(self.trail_length_max.numpy()[0])
        slices = max(1, min(TRAIL_SLICES_MAX, math.ceil(longest / (TRAIL_SLICE_LENGTH * self.radius))))
        for first in range(0, slices, self.slices_at_once):
            end = min(slices, first + self.slices_at_once)
            wp.launch(splat_trail_slices, dim=self.particles.particle_count,
                      inputs=[self.cells.arrays, self.trail_start, self.trail_end, self.trail_volume,
                              state.particle_face, self.particles.particle_fluid, self.surface.face_normal,
                              slices, first, end, self.radius, self._poly6],
                      outputs=[self.texel_slices, self.texel_ran_over], device=self.device)
            self._take_trail_slices(end - first)

    def take_trail_slice(self, fluid_fraction: np.ndarray) -> None:
        """Takes one slice of the trail in which each texel saw ``fluid_fraction`` of each fluid
        (shape (K, fluids), in the baker's texel order) into the trail and the stain, as
        :meth:`gather` takes each slice it sweeps."""
        self.texel_slices[:, 0, :].assign(fluid_fraction.reshape(self.texel_count, -1))
        self._take_trail_slices(1)

    def _take_trail_slices(self, count: int) -> None:
        wp.launch(take_trail_slices, dim=self.texel_count,
                  inputs=[self.texel_slices, count, self.texel_ran_over, self.texel_steady, self.texel_steady_fluid,
                          self.fluid_color, int(self.per_fluid), int(self.stain is not None)],
                  outputs=[self.texel_slice_fluid, self.texel_trail,
                           self.stain if self.stain is not None else self._no_stain,
                           self.stain_passage if self.stain_passage is not None else self.texel_slice_fluid],
                  device=self.device)

    def _volume_inputs(self, state: State) -> list:
        """The splat's particle volumes (the film pass's), or stand-ins without one."""
        if self.film is None:
            return [self._no_volume, self._no_volume, 0]
        return [state.particle_volume, self.film.fluid_parcel_volume, 1]

    def bake(self, state: State) -> dict[str, np.ndarray]:
        """The maps of one frame, as host images keyed by file stem ("color", "mask_paint", ...),
        uint8 or float32 as ``image_slots`` says; ``file_of(stem)`` writes them.

        Stain and wetness accumulate: call once per frame, in order. Every image is a view of one
        host buffer of its own, so it stays valid while the next frames bake.
        """
        self._gather_first(state)
        return self.unpack(self.compose().numpy())

    def frame_buffer(self, device, *, pinned: bool = False) -> wp.array:
        """An uninitialised buffer for a frame's images on ``device``: at least ``image_bytes``
        uint8, in rows of FRAME_BUFFER_ROW_BYTES."""
        width = min(self.image_bytes, FRAME_BUFFER_ROW_BYTES)
        return wp.empty((-(-self.image_bytes // width), width), dtype=wp.uint8, device=device, pinned=pinned)

    def bake_into(self, state: State, host_buffer: wp.array) -> dict[str, np.ndarray]:
        """:meth:`bake` into ``host_buffer`` (a :meth:`frame_buffer` on the CPU, pinned when the
        baker is on a GPU), whose views it returns. On a GPU the copy is queued behind the
        composition and the call returns before it lands: record an event after this call and
        wait for it before reading the images."""
        self._gather_first(state)
        if self.device.is_cpu:
            self.compose(host_buffer)
        else:
            if self._device_buffer is None:
                self._device_buffer = self.frame_buffer(self.device)
            wp.copy(host_buffer, self.compose(self._device_buffer))
        return self.unpack(host_buffer.numpy())

    def _gather_first(self, state: State) -> None:
        self.gather(state)
        if self.dye_at_start is None:
            self.dye_at_start = self._dye_totals()

    def compose(self, buffer: wp.array | None = None) -> wp.array:
        """Advances wetness and the remembered dye by the last :meth:`gather` (which lays the
        stain itself, slice by slice), and composes
        every map asked for into ``buffer`` (a new :meth:`frame_buffer` when None; ``image_slots``
        says where each map goes) on the baker's device, which it returns."""
        if "color" in self.maps and self.per_fluid:
            wp.launch(remember_dye, dim=self.texel_count,
                      inputs=[self.texel_fraction, self.texel_fluid_fraction, self.fluid_color, *self._wet_residue(),
                              self.srgb8_of_linear12],
                      outputs=[self.texel_dye8], device=self.device)
        if self.wetness is not None:
            if self.film is not None:
                self.film.dry_residue(self.wetness)
            wp.launch(dry_wetness, dim=self.texel_count,
                      inputs=[self.texel_trail, math.exp(-self.frame_dt / self.dry_time)],
                      outputs=[self.wetness], device=self.device)
            if self.film is not None:
                self.film.wet_residue(self.wetness, self.texel_fraction)
        if buffer is None:
            buffer = self.frame_buffer(self.device)
        for name, slot in self.image_slots.items():
            self._compose_map(name, self._device_view(buffer, slot, name))
        return buffer

    def unpack(self, buffer: np.ndarray) -> dict[str, np.ndarray]:
        """The images in a host copy of a :meth:`compose` buffer, as views keyed by file stem."""
        buffer = buffer.reshape(-1)
        images = {}
        for name, slot in self.image_slots.items():
            view = buffer[slot.offset:slot.offset + slot.size].view(slot.dtype).reshape(slot.shape)
            if name == "mask":
                images.update((f"mask_{fluid}", view[f]) for f, fluid in enumerate(self.fluid_names))
            else:
                images[name] = view
        return images

    def file_of(self, stem: str) -> MapFile:
        """How the images named ``stem`` (a map, or ``mask_<fluid>``) are written."""
        return self.map_files["mask" if stem not in self.map_files else stem]

    def describe_maps(self) -> dict[str, dict]:
        """The report's ``maps``: each map's file pattern, format, depth and metadata."""
        described = {}
        for name, file in self.map_files.items():
            bits = {"srgb8": 8, "linear8": 8, "unit": file.png_bits, "metres": 16}[file.encoding]
            depth = file.exr_pixel if file.format == "exr" else f"{bits}-bit"
            stem = "mask_<fluid>" if name == "mask" else name
            tile = None if self.udim is None else TILE_TOKEN
            described[name] = {"files": file.name(stem, 1, tile).replace(".0001.", ".####."), "format": file.format,
                               "depth": depth, **{key.removeprefix("flowtex:"): value for key, value in file.metadata}}
            if name == "height":
                described[name]["height_scale_m"] = self.height_scale
        return described

    def _map_file(self, name: str, scene: Scene) -> MapFile:
        encoding, png_bits, exr_pixel = MAP_ENCODINGS[name]
        file_format = scene.map_format(name)
        metadata = {
            "thickness": {"flowtex:unit": "micrometres" if file_format == "png" else "metres"},
            "height": {"flowtex:height_scale_m": f"{self.height_scale:.9g}"},
            "normal": {"flowtex:normal_convention": scene.normal_convention, "flowtex:tangent_space": "mikktspace"},
            "roughness": {"flowtex:base_roughness": f"{self.base_roughness:g}",
                          "flowtex:wet_roughness": f"{WET_ROUGHNESS:g}"},
        }.get(name, {})
        return MapFile(file_format, encoding, png_bits, exr_pixel, tuple(metadata.items()))

    @property
    def images_per_frame(self) -> int:
        """Images a frame's maps make: one per map, one per fluid for the masks, each once per UDIM tile."""
        tiles = 1 if self.udim is None else len(self.udim.tiles)
        return tiles * sum(len(self.fluid_names) if name == "mask" else 1 for name in self.image_slots)

    def files_of(self, stem: str, frame: int, image: np.ndarray):
        """``(file name, image)`` of each file a frame's image named ``stem`` makes: itself, or
        one per UDIM tile, cut from the stacked image."""
        file = self.file_of(stem)
        if self.udim is None:
            return [(file.name(stem, frame), image)]
        return [(file.name(stem, frame, tile), part) for tile, part in self.udim.split(image)]

    def _dye_totals(self) -> np.ndarray:
        """Each fluid's fraction integrated over the surface: the dye the last gathered frame's
        textures hold, in units of fluid area. Every texel counts, also those too faint to show."""
        per_fluid = self.texel_fluid_fraction.numpy() if self.per_fluid else self.texel_fraction.numpy()[:, None]
        return self.texel_area @ per_fluid.astype(np.float64)

    def dye_conservation(self) -> dict[str, float]:
        """Each fluid's dye in the last frame baked over its dye in the first, by fluid name: 1 when
        the textures still hold all of it; less where fluid has gone where no texel shows it (an
        overlapping or missing UV island) or thinned over an open border; empty before any bake.
        (The first frame's totals are taken as it bakes, the last's from the sums still on the
        device, so a GPU copies the per-texel sums to the host twice per bake, not every frame.)"""
        if self.dye_at_start is None:
            return {}
        now = self._dye_totals()
        ratio = np.divide(now, self.dye_at_start, out=np.zeros_like(now), where=self.dye_at_start > 0.0)
        return {name: float(r) for name, r in zip(self.fluid_names, ratio)}

    def _device_view(self, buffer: wp.array, slot: ImageSlot, name: str) -> wp.array:
        """A map's slot of ``buffer`` as the array its kernel writes: one word per RGBA texel,
        one byte per greyscale texel, (texels, 3) bytes for RGB, (fluids, texels) for masks."""
        texels = self.texel_map.width * self.texel_map.height
        dtype, shape = {"color": (wp.uint32, texels), "stain": (wp.uint32, texels), "wetness": (wp.uint8, texels),
                        "mask": (wp.uint8, (len(self.fluid_names), texels)), "flow": (wp.uint8, (texels, 3)),
                        "composite": (wp.uint8, (texels, 3)), "thickness": (wp.float32, texels),
                        "height": (wp.float32, texels), "normal": (wp.vec3, texels),
                        "roughness": (wp.float32, texels)}[name]
        return wp.array(ptr=buffer.ptr + slot.offset, dtype=dtype, shape=shape, device=self.device)

    def _compose_map(self, name: str, image: wp.array) -> None:
        texels = self.texel_map.width * self.texel_map.height
        source, fraction, per_fluid = self.image_source, self.texel_fraction, int(self.per_fluid)
        if name == "color":
            wet, _, with_film = self._wet_residue()
            launch = (compose_color_image, texels, [source, fraction, self.texel_dye8, per_fluid, wet, with_film,
                                                    self.clear])
        elif name == "stain" and self.film is not None:
            launch = self.film.stain_launch(source, self.stain, fraction, self.clear, self.fluid_color,
                                             self.srgb8_of_linear12)
        elif name == "stain":
            launch = (compose_stain_image, texels, [source, self.stain, self.clear, self.srgb8_of_linear12])
        elif name == "wetness":
            launch = (compose_wetness_image, texels, [source, self.wetness])
        elif name == "mask":
            launch = (compose_mask_images, (len(self.fluid_names), texels),
                      [source, fraction, self.texel_fluid_fraction, per_fluid])
        elif name == "flow":
            launch = (compose_flow_image, texels, [source, fraction, self.texel_velocity, self.texel_face,
                                                   self.face_uv_of_velocity, self.speed_reference])
        elif name in ("thickness", "height"):
            residue = self.residue_thickness
            launch = (compose_thickness_image, texels,
                      [source, fraction, self.texel_fluid_fraction, self.fluid_film_m, per_fluid,
                       residue if residue is not None else self.fluid_film_m, int(residue is not None),
                       1.0 if name == "thickness" else 1.0 / self.height_scale])
        elif name == "normal":
            launch = (compose_normal_image, texels, [source, self.texel_slope, self.texel_face, self.texel_bary,
                                                     self.corner_tangent, self.corner_normal, self.face_sign,
                                                     self.green_sign])
        elif name == "roughness":
            launch = (compose_roughness_image, texels, [source, self.wetness, self.base_roughness, WET_ROUGHNESS])
        else:
            launch = (compose_composite_image, texels, [source, fraction, self.texel_fluid_fraction, self.fluid_color,
                                                        per_fluid, *self._wet_residue(), self.base_color, self.base_color8,
                                                        self.srgb8_of_linear12])
        kernel, dim, inputs = launch
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=[image], device=self.device)

    def _wet_residue(self) -> list:
        """The colour maps' view of the film: the wet residue's opacity, the fluid that left it and
        1, or stand-ins and 0 where the scene has no film."""
        if self.film is None:
            return [self._no_stain_opacity, self._no_residue_fluid, 0]
        return [self.film.residue_wet, self.film.residue_fluid, 1]

    def _flow_frames(self) -> np.ndarray:
        """Per face, the 2x3 map J^+ = G^-1 J^T from a 3D velocity to a UV velocity."""
        jacobian = self.surface.face_jacobian.numpy().astype(np.float64)
        metric = uv_metrics(jacobian)
        det = np.linalg.det(metric)
        ok = np.abs(det) > 1e-20
        inverse = np.zeros_like(metric)
        inverse[ok] = np.linalg.inv(metric[ok])
        return np.einsum("nij,nkj->nik", inverse, jacobian).astype(np.float32)


def srgb_words(linear_rgb: np.ndarray) -> np.ndarray:
    """Linear RGB (N, 3) as the image kernels' words: sRGB bytes (images.linear_to_srgb8), alpha 0."""
    rgb8 = linear_to_srgb8(linear_rgb)
    return np.concatenate([rgb8, np.zeros((len(rgb8), 1), np.uint8)], axis=1).view(np.uint32)[:, 0]


def _base_colors(mesh: MeshData, texel_map: TexelMap, covered: np.ndarray) -> np.ndarray:
    """The asset's own colour (linear RGB) at every covered texel: material colour times texture."""
    face = texel_map.texel_face.numpy()[covered]
    bary = texel_map.texel_bary.numpy()[covered]
    colors = np.ones((len(covered), 3), dtype=np.float32)
    material = mesh.face_material[face]
    for index, mat in enumerate(mesh.materials):
        here = material == index
        if not np.any(here):
            continue
        color = srgb_to_linear(np.asarray(mat.base_color[:3], dtype=np.float32))
        colors[here] = color
        if mat.base_texture is not None and mesh.source_face_uvs is not None:
            face_uvs = np.nan_to_num(mesh.source_face_uvs[face[here]])
            colors[here] = color * sample_base_texture(linear_base_texture(mat.base_texture), face_uvs, bary[here])
    return colors


def linear_base_texture(texture: PIL.Image.Image | dict[int, PIL.Image.Image]) -> np.ndarray | dict[int, np.ndarray]:
    """A material's base texture (an image, or a UDIM set of them by tile) as linear RGB, float32."""
    if isinstance(texture, dict):
        return {tile: linear_base_texture(image) for tile, image in texture.items()}
    return srgb_to_linear(np.asarray(texture.convert("RGB"), dtype=np.float32) / np.float32(255.0))


def sample_base_texture(texture: np.ndarray | dict[int, np.ndarray], face_uvs: np.ndarray,
                        bary: np.ndarray) -> np.ndarray:
    """Bilinear samples of a base texture at points of faces, shape (N, C).

    Args:
        texture: One image (H, W, C), repeating over the UV plane (glTF's default), or a UDIM set
            {tile: image}: each point reads its face's tile (where the face's UV centroid lies,
            as udim.udim_layout places faces), repeating within that tile, so filtering at a
            tile's edge stays on it; a face on a tile the set lacks reads 1 (the material colour).
        face_uvs: Each point's face's UVs, shape (N, 3, 2), finite.
        bary: Each point's barycentric coordinates in its face, shape (N, 3).
    """
    uv = np.einsum("nk,nkd->nd", bary, face_uvs)
    if not isinstance(texture, dict):
        return sample_bilinear_wrapped(texture, uv)
    tile = tile_of_cells(np.floor(face_uvs.mean(axis=1)))
    samples = np.ones((len(uv), next(iter(texture.values())).shape[-1]), dtype=np.float32)
    for number, image in texture.items():
        here = tile == number
        samples[here] = sample_bilinear_wrapped(image, uv[here])
    return samples


def sample_bilinear_wrapped(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` (H, W, C) at ``uv`` (N, 2), repeating outside [0, 1] (glTF's default)."""
    height, width = image.shape[:2]
    x = uv[:, 0] * width - 0.5
    y = (1.0 - uv[:, 1]) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    x1, y1 = (x0 + 1) % width, (y0 + 1) % height
    x0, y0 = x0 % width, y0 % height
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy
