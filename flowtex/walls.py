"""Walls with a full kernel: boundary samples behind open borders and obstacle outlines.

A particle next to a wall is missing the neighbours the wall's side of its kernel would hold.
Without them its density is too low and the fluid's own pressure presses it onto the wall,
where only the walk's slip reflection (or the obstacle guard) holds it: particles crowd onto
the wall line and the pressure of that pile, pointing along the line, launches them
(docs/ACCURACY.md, "Walls"). Here the wall's side of the kernel is filled, after Akinci et al.
2012 ("Versatile rigid-fluid coupling for incompressible SPH"), by static samples of the solid:

- behind an open border, an apron in the border face's plane continued past the edge, one
  kernel radius deep, with a fan of samples round each convex border corner;
- behind an obstacle's outline, the solid part of the surface itself, up to a kernel radius in.

Each sample b stands for a small area V_b of the wall (the regions are cut into triangles a
quarter of a smoothing length wide and each contributes its centroid: the midpoint rule), so
Σ_b V_b f(x_b) is the integral of f over the wall's side of the kernel. A sample adds
Ψ_b W_ib to a particle's density, Ψ_b = ρ0 V_b (Akinci's boundary volume times the rest
density), and its pressure force is the gradient of the compression energy that share stores,
so the walls neither make nor lose energy (:func:`eval_wall_forces` derives it;
:func:`total_energy` measures it). Friction takes the sample as an image of the particle whose
velocity is reflected in the wall (slip) or reversed (no-slip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from flowtex.indicators import elastic_energy_per_mass
from flowtex.obstacles import Obstacles
from flowtex.particles import ParticleModel
from flowtex.scene import Obstacle
from flowtex.sph import (
    FACING_COS,
    counts_as_neighbor,
    gradient_moment,
    in_plane,
    poly6_constant,
    pressure_of,
    pressure_pair_accel,
    pressure_term,
    spiky_gradient_constant,
    spiky_moment_term,
    viscosity_pair_weight,
    w_poly6,
    wendland_moment_term,
)
from flowtex.state import State
from flowtex.surface import Surface
from flowtex.uv_maps import face_tile_uvs, tile_images

WALL_MODES = ("slip", "no_slip")
# Wall regions are cut into triangles this many to a smoothing length: the midpoint rule then
# integrates the density kernel over the half disc beyond a border to 0.1% (0.5% half a spacing
# from it, 1.2% at a square corner; tests/test_walls.py). Four to a smoothing length gave 0.0%,
# 0.2% and 0.3% with four times the samples, whose grid queries made a step of 30000
# particles on the unit plane 111-120 ms long against 95-97 ms (this 2-core CPU, shared).
SAMPLES_PER_SMOOTHING_LENGTH = 2
# An obstacle's outline cuts its triangles anywhere, so the midpoint rule's error there is first
# order in their size: at four to a smoothing length the density a wall gives a point on a disc's
# outline is within 3.3% of rho0 (0.1% on average along it), at two within 7% (2.2% on average).
OBSTACLE_SAMPLES_PER_SMOOTHING_LENGTH = 4
# A fan round a convex border corner turns by at most this much per triangle.
FAN_STEP_DEGREES = 15.0
# No-slip images move at -(d_b / d_i) v (Morris, Fox & Zhu 1997), d_i floored at this many
# smoothing lengths (an eighth of a spacing), so a particle that reaches the wall line does not
# meet images of unbounded speed. The first row of a channel's fluid settles closer to the wall
# than half a spacing: flooring d_i at h/8, or capping the ratio at 1.5 (as is common) or 4,
# let the channel slip, its velocity error 17%, 24% and 15% against 13% (tests/test_walls.py,
# measured with the walls sampled four to a smoothing length; two to it, 10.2% with h/32).
NO_SLIP_MIN_DISTANCE = 0.03125


@dataclass(frozen=True)
class WallSampleArrays:
    """Wall samples on the host, each row one sample.

    Attributes:
        x: Position, shape (B, 3) [simulation units].
        normal: Unit normal of the plane the sample lies in, shape (B, 3): the facing rule
            keeps the two sides of a thin wall apart, as it does for particles.
        inward: Unit direction in that plane from the sample towards the fluid, across the
            wall line, shape (B, 3).
        depth: Distance of the sample behind the wall line, shape (B,) [simulation units].
        area: Area the sample stands for, V_b, shape (B,) [simulation units^2].
    """

    x: np.ndarray
    normal: np.ndarray
    inward: np.ndarray
    depth: np.ndarray
    area: np.ndarray

    @staticmethod
    def join(parts: list[WallSampleArrays]) -> WallSampleArrays:
        return WallSampleArrays(*(np.concatenate([getattr(p, name) for p in parts]) for name in
                                  ("x", "normal", "inward", "depth", "area")))

    def __len__(self) -> int:
        return len(self.area)


def triangle_centroids(corners: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The centroids of each triangle (T, 3, 3) cut into n² equal triangles, n the smallest that
    makes their edges at most ``spacing``: the midpoint rule over the triangles. Returns the
    centroids (S, 3), the area each stands for (S,) and the triangle each comes from (S,)."""
    longest = np.max(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2), axis=1)
    cuts = np.maximum(1, np.ceil(longest / spacing)).astype(int)
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    points, areas, owners = [np.zeros((0, 3))], [np.zeros(0)], [np.zeros(0, dtype=int)]
    for n in np.unique(cuts):
        chosen = np.flatnonzero(cuts == n)
        i, j = np.nonzero(np.add.outer(np.arange(n), np.arange(n)) <= n - 1)
        up = np.stack([i + 1.0 / 3.0, j + 1.0 / 3.0], axis=1)
        down = (np.stack([i, j], axis=1) + 2.0 / 3.0)[i + j <= n - 2]
        b12 = np.concatenate([up, down]) / n
        bary = np.column_stack([1.0 - b12.sum(axis=1), b12])
        points.append(np.einsum("sk,tkd->tsd", bary, corners[chosen]).reshape(-1, 3))
        areas.append(np.repeat(area[chosen] / n**2, len(bary)))
        owners.append(np.repeat(chosen, len(bary)))
    return np.concatenate(points), np.concatenate(areas), np.concatenate(owners)


def _border_edges(surface: Surface) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The walk's walls: edges of walkable faces with no face across. Returns each edge's end
    vertices (E, 2), its face (E,) and its outward direction in the face's plane (E, 3)."""
    adjacent = surface.face_adjacent.numpy()
    walkable = surface.walkable_faces
    face, corner = np.nonzero(adjacent[walkable] < 0)
    face = walkable[face]
    faces = surface.host_faces
    ends = np.stack([faces[face, (corner + 1) % 3], faces[face, (corner + 2) % 3]], axis=1)
    a, b = surface.host_points[ends[:, 0]], surface.host_points[ends[:, 1]]
    opposite = surface.host_points[faces[face, corner]]
    along = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    into_face = (opposite - a) - np.einsum("ed,ed->e", opposite - a, along)[:, None] * along
    outward = -into_face / np.linalg.norm(into_face, axis=1, keepdims=True)
    return ends, face, outward


def border_wall_samples(surface: Surface, h: float) -> WallSampleArrays:
    """Samples behind every open border: a strip one smoothing length deep beyond each border
    edge, in its face's plane, and at each convex border corner a fan between the two strips
    (the corner's share of the kernel that neither strip covers). Where a border turns the
    other way (a reflex corner) the two strips overlap there, which this does not undo."""
    ends, face, outward = _border_edges(surface)
    spacing = h / SAMPLES_PER_SMOOTHING_LENGTH
    points = surface.host_points
    a, b = points[ends[:, 0]], points[ends[:, 1]]
    a_out, b_out = a + h * outward, b + h * outward
    strips = np.concatenate([np.stack([a, b, b_out], axis=1), np.stack([a, b_out, a_out], axis=1)])
    x, area, owner = triangle_centroids(strips, spacing)
    edge = owner % max(len(face), 1)
    depth = np.einsum("sd,sd->s", x - a[edge], outward[edge])
    parts = [WallSampleArrays(x, surface.host_face_normal[face[edge]], -outward[edge], depth, area)]

    corner, fans, fan_edge = _corner_fans(ends, outward, points, h)
    x, area, owner = triangle_centroids(fans, spacing)
    offset = x - corner[owner]
    depth = np.linalg.norm(offset, axis=1)
    parts.append(WallSampleArrays(x, surface.host_face_normal[face[fan_edge[owner]]],
                                  -offset / np.maximum(depth, 1e-30)[:, None], depth, area))
    return WallSampleArrays.join(parts)


def _corner_fans(ends: np.ndarray, outward: np.ndarray, points: np.ndarray, h: float):
    """Triangles of the fans round convex border corners: where two border edges meet at a
    vertex and the strip of each leaves a gap beside the other (the second edge runs away from
    the first's outward side), a fan of radius h turning from one outward direction to the
    other. Returns the corner point per triangle (T, 3), the triangles (T, 3, 3) and the border
    edge whose face's normal each takes (T,)."""
    corners, triangles, edges_of = [], [], []
    by_vertex: dict[int, list[int]] = {}
    for edge, (u, v) in enumerate(ends):
        by_vertex.setdefault(int(u), []).append(edge)
        by_vertex.setdefault(int(v), []).append(edge)
    for vertex, edges in by_vertex.items():
        if len(edges) != 2:
            continue
        first, second = edges
        far = ends[second][0] if ends[second][1] == vertex else ends[second][1]
        o1, o2 = outward[first], outward[second]
        angle = math.acos(float(np.clip(o1 @ o2, -1.0, 1.0)))
        if o1 @ (points[far] - points[vertex]) >= 0.0 or angle < 1e-3:
            continue
        steps = max(1, math.ceil(math.degrees(angle) / FAN_STEP_DEGREES))
        t = np.linspace(0.0, 1.0, steps + 1)[:, None]
        rim = points[vertex] + h * (np.sin((1.0 - t) * angle) * o1 + np.sin(t * angle) * o2) / math.sin(angle)
        for k in range(steps):
            triangles.append([points[vertex], rim[k], rim[k + 1]])
            corners.append(points[vertex])
            edges_of.append(first)
    return np.array(corners).reshape(-1, 3), np.array(triangles).reshape(-1, 3, 3), np.array(edges_of, dtype=int)


def obstacle_wall_samples(surface: Surface, obstacles: list[Obstacle], solids: Obstacles, h: float) -> WallSampleArrays:
    """Samples of the solid part of the surface within a smoothing length of the free part: the
    faces an obstacle may touch (a conservative test per kind) cut into small triangles, whose
    centroids inside a solid and within h (and a spacing) of a free centroid are kept. Each one's depth is the
    distance to the nearest free centroid, its inward direction the solid's outward normal."""
    faces = _faces_obstacles_may_touch(surface, obstacles)
    corners = surface.host_points[surface.host_faces[faces]]
    spacing = h / OBSTACLE_SAMPLES_PER_SMOOTHING_LENGTH
    x, area, owner = triangle_centroids(corners, spacing)
    face = faces[owner]
    bary = _barycentrics(corners[owner], x)
    solid = solids.inside(face, bary, x)
    free = x[~solid]
    if not solid.any() or not len(free):
        return WallSampleArrays(*(np.zeros((0, 3)),) * 3, np.zeros(0), np.zeros(0))
    # the nearest free centroid lies up to a spacing beyond the outline
    depth, _ = cKDTree(free).query(x[solid], distance_upper_bound=h + spacing)
    near = np.isfinite(depth)
    kept = np.flatnonzero(solid)[near]
    inward = solids.outward_normal(face[kept], bary[kept], x[kept])
    return WallSampleArrays(x[kept], surface.host_face_normal[face[kept]], inward, depth[near], area[kept])


def scene_wall_samples(surface: Surface, obstacles: list[Obstacle], solids: Obstacles | None,
                       h: float) -> WallSampleArrays:
    """The samples behind the surface's open borders and, with ``solids``, the obstacles' outlines."""
    parts = [border_wall_samples(surface, h)]
    if solids is not None:
        parts.append(obstacle_wall_samples(surface, obstacles, solids, h))
    return WallSampleArrays.join(parts)


def wall_kernel_share(samples: WallSampleArrays, x: np.ndarray, normal: np.ndarray,
                      h: float) -> tuple[np.ndarray, np.ndarray]:
    """Σ_b V_b W_poly6(|x_i - x_b|) at points x (N, 3) whose faces have normals (N, 3), with the
    facing rule: the share of each point's kernel the walls fill, what :func:`eval_wall_density`
    adds (times ρ0), on the host; and beside it the walls' share Σ_b V_b r W_spiky'(r) of the
    pressure gradient's moment sum (:func:`flowtex.sph.gradient_moment`, also times ρ0)."""
    share, moment = np.zeros(len(x)), np.zeros(len(x))
    if len(samples) == 0:
        return share, moment
    poly6, spiky_grad = poly6_constant(h), spiky_gradient_constant(h)
    for i, near in enumerate(cKDTree(samples.x).query_ball_point(x, h)):
        if near:
            near = np.asarray(near)
            facing = near[samples.normal[near] @ normal[i] >= FACING_COS]
            r = np.minimum(np.linalg.norm(samples.x[facing] - x[i], axis=1), h)
            share[i] = np.sum(samples.area[facing] * poly6 * (h * h - r * r) ** 3)
            moment[i] = np.sum(samples.area[facing] * spiky_grad * (h - r) ** 2 * r)
    return share, moment


def _faces_near(surface: Surface, samples: WallSampleArrays, h: float) -> np.ndarray:
    """1 for each face some sample lies within h of (a particle there may reach the wall), else
    0, shape (F,): the walls' passes skip the others' grid queries, most of a scene's particles."""
    corners = surface.host_points[surface.host_faces]
    center = corners.mean(axis=1)
    radius = np.linalg.norm(corners - center[:, None], axis=2).max(axis=1)
    distance, _ = cKDTree(samples.x).query(center)
    return (distance <= h + radius).astype(np.int32)


def _barycentrics(corners: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Barycentrics of points x (S, 3) in their triangles (S, 3, 3)."""
    e1, e2, d = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], x - corners[:, 0]
    g11, g12, g22 = (np.einsum("sd,sd->s", p, q) for p, q in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("sd,sd->s", d, e1), np.einsum("sd,sd->s", d, e2)
    det = g11 * g22 - g12 * g12
    b1, b2 = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
    return np.column_stack([1.0 - b1 - b2, b1, b2])


def _faces_obstacles_may_touch(surface: Surface, obstacles: list[Obstacle]) -> np.ndarray:
    """Walkable faces that may hold solid: a sphere reaching the face's bounding sphere, a box
    overlapping its bounding box, or a mask with white texels in its UV bounding box."""
    faces = surface.walkable_faces
    corners = surface.host_points[surface.host_faces[faces]]
    center = corners.mean(axis=1)
    radius = np.linalg.norm(corners - center[:, None], axis=2).max(axis=1)
    lower, upper = corners.min(axis=1), corners.max(axis=1)
    tile_uvs, face_tile = face_tile_uvs(surface)
    touched = np.zeros(len(faces), dtype=bool)
    for o in obstacles:
        if o.kind == "sphere":
            c, r = surface.simulation_lengths(o.center), float(surface.simulation_lengths(o.radius))
            touched |= np.linalg.norm(center - c, axis=1) < r + radius
        elif o.kind == "box":
            lo, hi = surface.simulation_lengths(o.lower), surface.simulation_lengths(o.upper)
            touched |= np.all((upper >= lo) & (lower <= hi), axis=1)
        else:
            for tile, image in enumerate(tile_images(o.image, surface.udim)):
                here = np.flatnonzero(face_tile[faces] == tile)
                if image is not None and len(here):
                    touched[here] |= _mask_touches(image >= 0.5, tile_uvs[faces[here]])
    return faces[touched]


def _mask_touches(white: np.ndarray, face_uvs: np.ndarray) -> np.ndarray:
    """Whether each face's UV bounding box (F, 3, 2, within its tile) holds a white texel of a
    tile's mask ``white`` (H, W, bool), read from a summed-area table of the mask."""
    height, width = white.shape
    table = np.pad(white.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    u0, u1 = face_uvs[..., 0].min(axis=1), face_uvs[..., 0].max(axis=1)
    v0, v1 = face_uvs[..., 1].min(axis=1), face_uvs[..., 1].max(axis=1)
    c0 = np.clip(np.floor(u0 * width).astype(int), 0, width - 1)
    c1 = np.clip(np.floor(u1 * width).astype(int), 0, width - 1) + 1
    r0 = np.clip(np.floor((1.0 - v1) * height).astype(int), 0, height - 1)
    r1 = np.clip(np.floor((1.0 - v0) * height).astype(int), 0, height - 1) + 1
    return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0] > 0


@wp.struct
class WallArrays:
    """The wall samples on the device, as the walls' kernels read them (see WallSampleArrays),
    with their hash grid and, per face, whether a sample lies within h of it."""

    grid: wp.uint64
    x: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    inward: wp.array(dtype=wp.vec3)
    depth: wp.array(dtype=float)
    area: wp.array(dtype=float)
    face_near_wall: wp.array(dtype=wp.int32)


@wp.func
def image_velocity(v: wp.vec3, x_ib: wp.vec3, inward: wp.vec3, depth: float, no_slip: int, h: float):
    """The velocity of particle i's image in wall sample b. Slip: v reflected in the wall, so
    the pair feels only the motion across it. No-slip: -(d_b / d_i) v (Morris, Fox & Zhu 1997,
    sec. 3.3), d_i the particle's distance in front of the wall line (at least
    NO_SLIP_MIN_DISTANCE h): the velocity then runs linearly through zero on the wall line."""
    if no_slip == 0:
        return v - 2.0 * wp.dot(v, inward) * inward
    ahead = wp.max(wp.dot(x_ib, inward) - depth, NO_SLIP_MIN_DISTANCE * h)
    return -(depth / ahead) * v


@wp.kernel
def eval_wall_density(
    walls: WallArrays,
    particle_index: wp.array(dtype=wp.int32),
    particle_x: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    fluid_stiffness: wp.array(dtype=float),
    fluid_rest_density: wp.array(dtype=float),
    h: float,
    poly6: float,
    spiky_grad: float,
    wendland_grad: float,
    rho_sum: wp.array(dtype=float),
    moment_sums: wp.array(dtype=wp.vec2),
    kappa: wp.array(dtype=float),
    pressure_term_sum: wp.array(dtype=float),
    particle_rho: wp.array(dtype=float),
):
    """The wall's share of the density, added to the fluid's (Akinci et al. 2012, eq. 6):
    :math:`\\rho_i \\mathrel{+}= \\sum_b \\Psi_b W_{poly6}(|x_i - x_b|)`, :math:`\\Psi_b = \\rho_0 V_b`,
    which is :math:`\\rho_0 \\int W` over the wall's side of the kernel (midpoint rule), the
    density the missing fluid would give. The two moments (:func:`flowtex.sph.gradient_moment`)
    take the wall's share the same way, :math:`\\sum_b \\Psi_b r_{ib}^2 W'(r_{ib})/r_{ib}` for the spiky
    gradient and for Wendland's, so a particle against a wall has the full kernel's moments, not
    half of them (which the floor MOMENT_MIN would cut); then the viscosity's :math:`\\kappa_i` and
    the pressure term :math:`P_i = p_i / (\\kappa_i \\rho_i^2)` (:func:`flowtex.sph.pressure_term`) of the sums.

    Thread k is particle ``particle_index[k]``, whose fluid sums sit at k in ``rho_sum``,
    ``moment_sums`` (pressure's, viscosity's), ``kappa`` and ``pressure_term_sum`` (the particle
    order with neighbour lists, the cell order on a GPU). Particles on faces no sample comes
    within h of skip the grid query."""
    k = wp.tid()
    i = particle_index[k]
    face = particle_face[i]
    if walls.face_near_wall[face] == 0:
        return
    x = particle_x[i]
    n = face_normal[face]
    fluid = particle_fluid[i]
    wall = float(0.0)
    pressure_moment = float(0.0)
    viscous_moment = float(0.0)
    for b in wp.hash_grid_query(walls.grid, x, h):
        r = wp.length(x - walls.x[b])
        if r < h and counts_as_neighbor(n, walls.normal[b]):
            area = walls.area[b]
            wall += area * w_poly6(r, h, poly6)
            pressure_moment += area * spiky_moment_term(r, h, spiky_grad)
            viscous_moment += area * wendland_moment_term(r, h, wendland_grad)
    if wall == 0.0:
        return
    rest = fluid_rest_density[fluid]
    rho = rho_sum[k] + rest * wall
    sums = moment_sums[k] + rest * wp.vec2(pressure_moment, viscous_moment)
    rho_sum[k] = rho
    kappa[k] = gradient_moment(rho, sums[1])
    pressure = pressure_of(rho, fluid, fluid_stiffness, fluid_rest_density)
    pressure_term_sum[k] = pressure_term(pressure, rho, gradient_moment(rho, sums[0]))
    particle_rho[i] = rho


@wp.kernel
def eval_wall_forces(
    walls: WallArrays,
    particle_index: wp.array(dtype=wp.int32),
    particle_x: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
    particle_face: wp.array(dtype=wp.int32),
    particle_fluid: wp.array(dtype=wp.int32),
    face_normal: wp.array(dtype=wp.vec3),
    rho_sum: wp.array(dtype=float),
    kappa: wp.array(dtype=float),
    pressure_term_sum: wp.array(dtype=float),
    fluid_rest_density: wp.array(dtype=float),
    fluid_sound_speed: wp.array(dtype=float),
    fluid_viscosity: wp.array(dtype=float),
    no_slip: int,
    h: float,
    spiky_grad: float,
    wendland_grad: float,
    artificial_viscosity: float,
    particle_accel: wp.array(dtype=wp.vec3),
    viscous_sums: wp.array(dtype=float),
    viscous_rate: wp.array(dtype=float),
):
    """The wall's pressure and friction, added to the fluid's accelerations.

    Pressure, from the energy. The fluid's symmetric pressure force is the gradient of the
    compression energy :math:`E = \\sum_i m_i u(\\rho_i)`, :math:`u'(\\rho) = p/\\rho^2`: moving particle
    i changes its own density and its neighbours', the pair's two halves :math:`P_i` and
    :math:`P_j` (:func:`flowtex.sph.pressure_pair_accel`). A wall sample has no density of its own
    to change; it changes only i's, through the share :math:`\\Psi_b W_{ib}`
    (:func:`eval_wall_density`), so :math:`-\\frac{1}{m_i}\\partial E/\\partial x_i` gains
    :math:`-\\sum_b \\Psi_b P_i \\nabla_i W_{ib}` (Akinci et al. 2012's boundary force): the
    pair term with the sample's pressure term zero, :math:`P_i = p_i/(\\kappa_i \\rho_i^2)` divided by
    i's moment as the fluid's pairs are. Kinetic, gravity's and this compression energy are then
    conserved together up to the time step's error (:func:`total_energy`; tests/test_walls.py).
    It pushes i away from the wall as i's density rises towards it. It is half of what would
    cancel the push of the fluid's half kernel in fluid of uniform pressure, so the row at a
    wall settles a little closer and denser than the interior (docs/DESIGN_NOTES.md, "Walls",
    measured); mirroring i's pressure onto the sample in the symmetric pair term,
    :math:`-\\sum_b \\Psi_b (P_i + P_i) \\nabla W_{ib}`, or taking the fluid's pressure round the sample
    (Adami et al. 2012) balances that push but is no energy's gradient, and measured it gives energy.

    Friction. The pair's artificial viscosity, with the image's velocity
    (:func:`image_velocity`), damps motion into the wall (slip) or any motion along it too
    (no-slip, Akinci's boundary friction, eq. 11). For a viscous fluid on a no-slip wall
    Morris's laminar term (:func:`flowtex.sph.viscosity_pair_weight`, the image's viscosity and
    :math:`\\kappa \\rho` i's) with the image's velocity holds the velocity at the wall line to zero
    (Morris, Fox & Zhu 1997); its weights join the particle's fluid sum ``viscous_sums[k]``, and
    the total bounds ``viscous_rate``, the time step's viscous limit."""
    k = wp.tid()
    i = particle_index[k]
    face = particle_face[i]
    if walls.face_near_wall[face] == 0:
        return
    x = particle_x[i]
    v = particle_v[i]
    n = face_normal[face]
    fluid = particle_fluid[i]
    rho = rho_sum[k]
    term = pressure_term_sum[k]
    weight = kappa[k] * rho
    rest = fluid_rest_density[fluid]
    sound = fluid_sound_speed[fluid]
    nu = fluid_viscosity[fluid]
    viscous = no_slip != 0 and nu > 0.0
    pressure_accel = wp.vec3(0.0)
    viscous_accel = wp.vec3(0.0)
    rate = float(0.0)
    for b in wp.hash_grid_query(walls.grid, x, h):
        x_ib = x - walls.x[b]
        r = wp.length(x_ib)
        if r < h and counts_as_neighbor(n, walls.normal[b]):
            mass = rest * walls.area[b]
            v_b = image_velocity(v, x_ib, walls.inward[b], walls.depth[b], no_slip, h)
            pressure_accel += pressure_pair_accel(x_ib, v - v_b, term, 0.0, rho, rho, mass, sound, h, spiky_grad,
                                                  artificial_viscosity)
            if viscous:
                w = viscosity_pair_weight(r, nu, nu, weight, weight, mass, h, wendland_grad)
                viscous_accel += w * (in_plane(v_b, n) - v)
                rate += w
    particle_accel[i] = particle_accel[i] + in_plane(pressure_accel, n) + viscous_accel
    if viscous:
        wp.atomic_max(viscous_rate, 0, viscous_sums[k] + rate)


@dataclass(eq=False)
class Walls:
    """The scene's wall samples on the device, and the two passes that read them.

    Attributes:
        samples: The samples on the host (for reports and tests).
        no_slip: Whether the scene's walls hold the fluid (``wall = "no_slip"``) or let it slide.
        arrays: The samples on the device, as the kernels read them.
        grid: The samples' hash grid (kept alive here; ``arrays.grid`` is its id).
    """

    surface: Surface
    samples: WallSampleArrays
    no_slip: bool
    arrays: WallArrays
    grid: wp.HashGrid

    @staticmethod
    def build(surface: Surface, particles: ParticleModel, obstacles: list[Obstacle], solids: Obstacles | None,
              mode: str) -> Walls | None:
        """The walls behind the surface's open borders and the obstacles' outlines, sampled for
        the particles' smoothing length; None when there are neither (nothing is built or run)."""
        h = particles.smoothing_length
        samples = scene_wall_samples(surface, obstacles, solids, h)
        if len(samples) == 0:
            return None
        device = surface.device
        arrays = WallArrays()
        arrays.x = wp.array(samples.x, dtype=wp.vec3, device=device)
        arrays.normal = wp.array(samples.normal, dtype=wp.vec3, device=device)
        arrays.inward = wp.array(samples.inward, dtype=wp.vec3, device=device)
        arrays.depth = wp.array(samples.depth, dtype=float, device=device)
        arrays.area = wp.array(samples.area, dtype=float, device=device)
        arrays.face_near_wall = wp.array(_faces_near(surface, samples, h), dtype=wp.int32, device=device)
        grid = surface.hash_grid(h)
        grid.build(arrays.x, h)
        arrays.grid = grid.id
        return Walls(surface=surface, samples=samples, no_slip=mode == "no_slip", arrays=arrays, grid=grid)

    def add_density(self, particles: ParticleModel, state: State, particle_index: wp.array, rho_sum: wp.array,
                    moment_sums: wp.array, kappa: wp.array, pressure_term_sum: wp.array, poly6: float,
                    spiky_grad: float, wendland_grad: float) -> None:
        """Adds the wall's density and moments to the fluid's sums (thread k is particle
        ``particle_index[k]``) and recomputes their kappa and pressure term; the state's
        densities follow."""
        wp.launch(eval_wall_density, dim=particles.particle_count,
                  inputs=[self.arrays, particle_index, state.particle_x, state.particle_face,
                          particles.particle_fluid, self.surface.face_normal, particles.fluid_stiffness,
                          particles.fluid_rest_density, particles.smoothing_length, poly6, spiky_grad,
                          wendland_grad],
                  outputs=[rho_sum, moment_sums, kappa, pressure_term_sum, state.particle_rho],
                  device=self.surface.device)

    def add_forces(self, particles: ParticleModel, state: State, particle_index: wp.array, rho_sum: wp.array,
                   kappa: wp.array, pressure_term_sum: wp.array, fluid_sound_speed: wp.array, spiky_grad: float,
                   wendland_grad: float, artificial_viscosity: float, particle_accel: wp.array,
                   viscous_sums: wp.array, viscous_rate: wp.array) -> None:
        """Adds the wall's pressure and friction to ``particle_accel``, and its viscous weights to
        the particles' sums ``viscous_sums`` (kept for no-slip walls of a viscous fluid), whose
        largest goes to ``viscous_rate``."""
        wp.launch(eval_wall_forces, dim=particles.particle_count,
                  inputs=[self.arrays, particle_index, state.particle_x, state.particle_v, state.particle_face,
                          particles.particle_fluid, self.surface.face_normal, rho_sum, kappa, pressure_term_sum,
                          particles.fluid_rest_density, fluid_sound_speed, particles.fluid_viscosity,
                          int(self.no_slip), particles.smoothing_length, spiky_grad, wendland_grad,
                          artificial_viscosity],
                  outputs=[particle_accel, viscous_sums, viscous_rate], device=self.surface.device)


def total_energy(simulation) -> dict[str, float]:
    """A neighbour-solver simulation's energies [mass x (simulation units/s)^2]: kinetic, gravity's
    potential (the model unturned) and compression, at the densities of the last step's density
    pass (the walls' share in them, which is all the walls store), and their sum, which a
    frictionless run conserves up to the time step's error. The pressure pushes with
    :math:`p / (\\kappa \\rho^2)` (:func:`flowtex.sph.pressure_term`), so the compression energy it
    releases is :math:`\\sum_i m_i u(\\rho_i) / \\kappa_i`, each compressed particle's :math:`\\kappa_i` read
    back from its pressure term."""
    particles, state, solver = simulation.particles, simulation.state, simulation.solver
    constants = particles.host_fluid
    fluid = particles.particle_fluid.numpy()
    mass = constants.mass[fluid].astype(np.float64)
    v = state.particle_v.numpy().astype(np.float64)
    x = state.particle_x.numpy().astype(np.float64)
    rho = state.particle_rho.numpy().astype(np.float64)
    rest, stiffness = constants.rest_density[fluid], constants.stiffness[fluid]
    pressure = stiffness * np.maximum(rho - rest, 0.0)
    compressed = pressure > 0.0
    # the pressure terms sit in particle order with neighbour lists, in cell order when sorted
    term = np.empty_like(rho)
    order = np.arange(len(rho)) if solver.sorted_cells is None else solver.sorted_cells.arrays.sorted_particle.numpy()
    term[order] = solver.particle_pressure_term.numpy()
    kappa = np.ones_like(rho)
    kappa[compressed] = pressure[compressed] / (term[compressed] * rho[compressed] ** 2)
    energies = {"kinetic": 0.5 * float(mass @ np.sum(v * v, axis=1)),
                "potential": -float(mass @ (x @ simulation.gravity_world)),
                "compression": float(mass @ (elastic_energy_per_mass(rho, rest, stiffness) / kappa))}
    energies["total"] = sum(energies.values())
    return energies
