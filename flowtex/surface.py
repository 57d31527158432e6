"""The static surface the fluid lives on: built once from a mesh, never changed, on one device.

This plays the part of a Model in Warp's and Newton's simulators. Particles refer to it by face
index and barycentric coordinates; everything here is read-only during a run.

The surface is stored in simulation units, not the mesh's own: one simulation unit is
``stats.length_unit`` mesh units, a power of two that makes the bounding-box diagonal 1 to 2
units long whatever the mesh was modelled in. The SPH constants (``4 / (pi h^8)``
and the like) then stay far inside float32's range for a mesh of any size, and because the scale
is a power of two the conversion is exact: a mesh and its copy scaled by 2^k simulate bit for bit
alike. Scene positions and radii, given in mesh units, are converted once where they become
device data (:meth:`Surface.simulation_lengths`); ``particles.meters_per_simulation_unit`` converts the scale.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from flowtex.mesh_io import DEGENERATE_AREA_FRACTION, MeshData
from flowtex.udim import UdimLayout
from flowtex.uv import seam_edges, uv_jacobians, uv_metrics

mat32 = wp.types.matrix(shape=(3, 2), dtype=wp.float32)

# Corner normals average the faces around a vertex that meet its own face at less than this
# angle, so a sphere's are smooth and a cube's stay sharp.
SMOOTHING_ANGLE_DEGREES = 60.0


@dataclass(frozen=True)
class SurfaceStats:
    """Counts that describe the topology, reported with every bake.

    ``area`` [simulation units^2] and ``diagonal`` (of the bounding box) [simulation units] are
    in the simulation's units; ``length_unit`` is how many mesh units one of those is.
    """

    face_count: int
    point_count: int
    degenerate_face_count: int
    border_edge_count: int
    nonmanifold_edge_count: int
    seam_edge_count: int
    component_count: int
    area: float
    diagonal: float
    length_unit: float

    def in_mesh_units(self) -> dict:
        """The statistics as reported: the area and diagonal in the mesh's own units."""
        return {**dataclasses.asdict(self), "area": self.area * self.length_unit**2,
                "diagonal": self.diagonal * self.length_unit}


@wp.struct
class SurfaceArrays:
    """The surface's device arrays as kernels that walk it see them; see :class:`Surface`."""

    points: wp.array(dtype=wp.vec3)
    faces: wp.array(dtype=wp.vec3i)
    face_normal: wp.array(dtype=wp.vec3)
    face_corner_normal: wp.array2d(dtype=wp.vec3)
    face_bary_grad: wp.array(dtype=wp.mat33)
    face_adjacent: wp.array(dtype=wp.vec3i)


@dataclass(frozen=True, eq=False)
class Surface:
    """A triangle mesh with the per-face geometry and adjacency that surface SPH needs.

    Lengths are in simulation units (see the module's docstring): ``stats.length_unit`` mesh
    units each.

    Attributes:
        device: The Warp device every array lives on.
        points: Welded vertex positions, shape (V,), wp.vec3 [simulation units].
        faces: Vertex indices per face, shape (F,), wp.vec3i.
        face_normal: Unit normal per face, shape (F,), wp.vec3; zero for degenerate faces.
        face_corner_normal: Smoothed normal at each corner of each face, shape (F, 3), wp.vec3:
            the mean of the normals of the faces around that corner's vertex within
            SMOOTHING_ANGLE_DEGREES of this face, in Max's weights (:func:`_corner_weights`).
            Interpolated across a face they give the smooth surface's normal, so forces that
            depend on the normal (gravity's share along the surface) vary smoothly from face to
            face instead of in steps, and the walk turns the velocity with the smooth surface.
        face_bary_grad: Per face, rows are the surface gradients of the three barycentric
            coordinates, shape (F,), wp.mat33 [1/simulation units]. ``face_bary_grad[f] @ d`` turns a
            tangent displacement d into the change of barycentrics.
        face_adjacent: Per face and corner k, the face across the edge opposite corner k, or -1
            where that edge is an open border (a wall), shape (F,), wp.vec3i. Seams in UV are
            not borders: adjacency is topological, over welded positions.
        face_jacobian: Per face the Jacobian J = [dP/du dP/dv] of the bake UV map, shape (F,),
            mat32 [simulation units per UV unit]; zero where the UV triangle is degenerate.
        face_metric: Per face the metric G = J^T J, shape (F,), wp.mat22.
        face_area: Area per face, shape (F,), float32 [simulation units^2].
        stats: Topology counts, the area and diagonal, and the length unit.
        bounds: (lower, upper) corners of the bounding box, each shape (3,), float64 [simulation units].
        udim: The UDIM tiles the bake UVs lie on (the mesh's), which the bake image stacks; None
            for one image.
    """

    device: wp.context.Device
    points: wp.array
    faces: wp.array
    face_normal: wp.array
    face_corner_normal: wp.array
    face_bary_grad: wp.array
    face_adjacent: wp.array
    face_jacobian: wp.array
    face_metric: wp.array
    face_area: wp.array
    stats: SurfaceStats
    bounds: tuple[np.ndarray, np.ndarray]
    host_points: np.ndarray
    host_faces: np.ndarray
    host_face_normal: np.ndarray
    host_face_area: np.ndarray
    host_face_uvs: np.ndarray
    udim: UdimLayout | None = None

    mat32 = mat32

    @staticmethod
    def from_mesh(mesh: MeshData, *, device=None) -> Surface:
        """Builds the surface of ``mesh`` on ``device`` (default: Warp's current device)."""
        device = wp.get_device(device)
        length_unit = simulation_length_unit(np.asarray(mesh.points, dtype=np.float64))
        points = np.asarray(mesh.points, dtype=np.float64) / length_unit
        faces = np.asarray(mesh.faces, dtype=np.int64)
        corners = points[faces]
        edge1 = corners[:, 1] - corners[:, 0]
        edge2 = corners[:, 2] - corners[:, 0]
        cross = np.cross(edge1, edge2)
        double_area = np.linalg.norm(cross, axis=1)
        lower, upper = points.min(axis=0), points.max(axis=0)
        diagonal = float(np.linalg.norm(upper - lower))
        degenerate = double_area <= 2.0 * DEGENERATE_AREA_FRACTION * diagonal**2
        normal = np.zeros_like(cross)
        normal[~degenerate] = cross[~degenerate] / double_area[~degenerate, None]

        adjacent, edge_counts = _face_adjacency(faces, degenerate)
        bary_grad = _barycentric_gradients(corners, normal, double_area, degenerate)
        jacobian = uv_jacobians(corners, np.asarray(mesh.face_uvs, dtype=np.float64))
        metric = uv_metrics(jacobian)

        stats = SurfaceStats(
            face_count=len(faces),
            point_count=len(points),
            degenerate_face_count=int(degenerate.sum()),
            border_edge_count=int(edge_counts["border"]),
            nonmanifold_edge_count=int(edge_counts["nonmanifold"]),
            seam_edge_count=len(seam_edges(faces, adjacent, np.asarray(mesh.face_uvs))),
            component_count=_component_count(adjacent, degenerate),
            area=float(0.5 * double_area.sum()),
            diagonal=diagonal,
            length_unit=length_unit,
        )
        return Surface(
            device=device,
            points=wp.array(points, dtype=wp.vec3, device=device),
            faces=wp.array(faces.astype(np.int32), dtype=wp.vec3i, device=device),
            face_normal=wp.array(normal, dtype=wp.vec3, device=device),
            face_corner_normal=wp.array(_corner_normals(faces, normal, _corner_weights(corners, degenerate)),
                                        dtype=wp.vec3, device=device),
            face_bary_grad=wp.array(bary_grad, dtype=wp.mat33, device=device),
            face_adjacent=wp.array(adjacent, dtype=wp.vec3i, device=device),
            face_jacobian=wp.array(jacobian, dtype=mat32, device=device),
            face_metric=wp.array(metric, dtype=wp.mat22, device=device),
            face_area=wp.array(0.5 * double_area, dtype=wp.float32, device=device),
            stats=stats,
            bounds=(lower, upper),
            host_points=points,
            host_faces=faces,
            host_face_normal=normal,
            host_face_area=0.5 * double_area,
            host_face_uvs=np.asarray(mesh.face_uvs, dtype=np.float64),
            udim=mesh.udim,
        )

    def simulation_lengths(self, values):
        """Positions or lengths given in mesh units (a scene's obstacles and sources), in
        simulation units, as float64; ``values`` is a number or a sequence of them."""
        return np.asarray(values, dtype=np.float64) / self.stats.length_unit

    def hash_grid(self, cell: float) -> wp.HashGrid:
        """A hash grid with one bucket per cell of width ``cell`` over the bounding box (at most
        128 a side): fewer buckets would fold distant cells onto the same one, and every query
        would then wade through points that are nowhere near."""
        lower, upper = self.bounds
        dims = [int(min(128, max(1, np.ceil((u - l) / cell) + 2))) for l, u in zip(lower, upper)]
        return wp.HashGrid(*dims, device=self.device)

    def smooth_normals(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Unit normals of the smooth surface at barycentrics ``bary`` (..., 3) of faces ``face``
        (...): the corner normals interpolated, as the walk takes them, float64 (..., 3)."""
        corner_normal = self.face_corner_normal.numpy().astype(np.float64)[face]
        normal = np.einsum("...k,...kd->...d", bary, corner_normal)
        return normal / np.linalg.norm(normal, axis=-1, keepdims=True)

    @functools.cached_property
    def arrays(self) -> SurfaceArrays:
        """The arrays a walk reads, in one struct, so kernels that walk take one argument for them."""
        arrays = SurfaceArrays()
        arrays.points = self.points
        arrays.faces = self.faces
        arrays.face_normal = self.face_normal
        arrays.face_corner_normal = self.face_corner_normal
        arrays.face_bary_grad = self.face_bary_grad
        arrays.face_adjacent = self.face_adjacent
        return arrays

    @functools.cached_property
    def walkable_faces(self) -> np.ndarray:
        """Indices of the faces that can carry fluid (non-degenerate), shape (W,), int64."""
        return np.flatnonzero(np.any(self.host_face_normal != 0.0, axis=1))


def simulation_length_unit(points: np.ndarray) -> float:
    """Mesh units per simulation unit for ``points`` (V, 3): the largest power of two not above
    their bounding-box diagonal, so the mesh is 1 to 2 units across; 1 for a mesh of no extent
    (which is refused later, not here)."""
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if len(points) else 0.0
    if not (diagonal > 0.0 and math.isfinite(diagonal)):
        return 1.0
    # frexp splits the diagonal exactly into m 2^e with 1/2 <= m < 1
    return math.ldexp(1.0, math.frexp(diagonal)[1] - 1)


def _face_adjacency(faces: np.ndarray, degenerate: np.ndarray) -> tuple[np.ndarray, dict]:
    """Neighbour across the edge opposite each corner; -1 at borders and non-manifold edges.

    An edge used by exactly two walkable faces links them. An edge of one face is an open
    border. An edge of three or more faces (non-manifold) is treated as a wall: there is no
    single surface to continue on.
    """
    face_count = len(faces)
    adjacent = np.full((face_count, 3), -1, dtype=np.int32)
    live = np.flatnonzero(~degenerate)
    # edge opposite corner k joins corners k+1 and k+2
    ends_a = faces[live][:, [1, 2, 0]].reshape(-1)
    ends_b = faces[live][:, [2, 0, 1]].reshape(-1)
    owner = np.repeat(live, 3)
    corner = np.tile(np.arange(3), len(live))
    key = np.minimum(ends_a, ends_b) * (faces.max() + 1) + np.maximum(ends_a, ends_b)
    order = np.argsort(key, kind="stable")
    key, owner, corner = key[order], owner[order], corner[order]
    _, start, count = np.unique(key, return_index=True, return_counts=True)
    pairs = start[count == 2]
    adjacent[owner[pairs], corner[pairs]] = owner[pairs + 1]
    adjacent[owner[pairs + 1], corner[pairs + 1]] = owner[pairs]
    return adjacent, {"border": int((count == 1).sum()), "nonmanifold": int((count > 2).sum())}


def _corner_normals(faces: np.ndarray, normal: np.ndarray, corner_weight: np.ndarray) -> np.ndarray:
    """Smoothed normal per face corner, shape (F, 3, 3), from per-corner weights (F, 3) of the
    face normals; see Surface.face_corner_normal."""
    corner_face = np.repeat(np.arange(len(faces)), 3)
    corner_vertex = faces.reshape(-1)
    order = np.argsort(corner_vertex, kind="stable")
    sorted_vertex, sorted_face = corner_vertex[order], corner_face[order]
    starts = np.flatnonzero(np.r_[True, sorted_vertex[1:] != sorted_vertex[:-1]])
    counts = np.diff(np.r_[starts, len(sorted_vertex)])
    group = np.repeat(np.arange(len(starts)), counts)
    # every corner paired with every corner at the same vertex
    pairs_per_corner = counts[group]
    left = np.repeat(np.arange(len(sorted_vertex)), pairs_per_corner)
    offset = np.arange(len(left)) - np.repeat(np.cumsum(pairs_per_corner) - pairs_per_corner, pairs_per_corner)
    right = starts[group[left]] + offset
    own, other = sorted_face[left], sorted_face[right]
    close = np.einsum("nd,nd->n", normal[own], normal[other]) > np.cos(np.radians(SMOOTHING_ANGLE_DEGREES))
    weighted = corner_weight.reshape(-1)[order][right[close], None] * normal[other[close]]
    summed = np.stack([np.bincount(left[close], weighted[:, d], minlength=len(sorted_vertex)) for d in range(3)], 1)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    smooth = np.where(length > 0, summed / np.maximum(length, 1e-300), normal[sorted_face])
    corner = np.empty_like(smooth)
    corner[order] = smooth
    return corner.reshape(len(faces), 3, 3)


def _corner_weights(corners: np.ndarray, degenerate: np.ndarray) -> np.ndarray:
    """Weight of each face's normal in the normal of each of its corners' vertices, shape (F, 3):
    sin(corner angle) / (|e1| |e2|) for the corner's two edges e1, e2, Max's weights (N. Max,
    "Weights for computing vertex normals from facet normals", J. Graphics Tools 4(2), 1999),
    which give the exact normal at every vertex of a mesh inscribed in a sphere. Measured on UV
    spheres of 64 x 32 to 256 x 128 and tori of 40 x 16 to 320 x 128: within 3e-6 degrees of the
    exact normal (rounding); area weights tilt the UV sphere's first rings by 0.95 to 0.23
    degrees towards their larger faces, an error that halves with the faces' size (first order)."""
    weights = np.zeros(corners.shape[:2])
    live = ~degenerate
    for k in range(3):
        e1 = corners[live, (k + 1) % 3] - corners[live, k]
        e2 = corners[live, (k + 2) % 3] - corners[live, k]
        weights[live, k] = np.linalg.norm(np.cross(e1, e2), axis=1) / (np.einsum("fd,fd->f", e1, e1)
                                                                      * np.einsum("fd,fd->f", e2, e2))
    return weights


def _barycentric_gradients(corners, normal, double_area, degenerate) -> np.ndarray:
    """Rows grad(b_k) = n x (edge opposite k) / (2A): the change of b_k per unit tangent step."""
    grads = np.zeros((len(corners), 3, 3))
    live = ~degenerate
    for k in range(3):
        edge = corners[live, (k + 2) % 3] - corners[live, (k + 1) % 3]
        grads[live, k] = np.cross(normal[live], edge) / double_area[live, None]
    return grads


def _component_count(adjacent: np.ndarray, degenerate: np.ndarray) -> int:
    """Connected components of walkable faces under edge adjacency."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    face_count = len(adjacent)
    rows, cols = np.nonzero(adjacent >= 0)
    graph = coo_matrix(
        (np.ones(len(rows)), (rows, adjacent[rows, cols])), shape=(face_count, face_count)
    )
    _, labels = connected_components(graph, directed=False)
    return len(np.unique(labels[~degenerate]))


@wp.func
def point_on_face(points: wp.array(dtype=wp.vec3), face: wp.vec3i, bary: wp.vec3):
    """The point at barycentric coordinates ``bary`` of triangle ``face`` of ``points``."""
    return bary[0] * points[face[0]] + bary[1] * points[face[1]] + bary[2] * points[face[2]]
