"""The field solver's static data: the grid of the field maps over a parameterisation, and the
seams a particle may be folded across (Moro et al. 2007, section 3; docs/FIELD_SOLVER.md).

Built once per solver on the host and handed to the kernels of :mod:`flowtex.solvers.field` as
Warp structs; nothing here changes during a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from flowtex.surface import Surface
from flowtex.texels import build_texel_map
from flowtex.uv import seam_edges, uv_areas, uv_islands, uv_jacobians, uv_metrics

# Texels around each island that still belong to it (they carry the fields a particle at the
# island's border interpolates from): two, so all four bilinear corners of a point on the border
# are labelled.
FIELD_PAD_TEXELS = 2
# With distance="surface" the texels visited are those of the metric ellipse grown, per face, by
# how much the metric shrinks over the faces within h of it (so the ellipse holds every texel whose
# surface point is within h), times this margin, and at most FOOTPRINT_MAX.
FOOTPRINT_MARGIN = 1.05
FOOTPRINT_MAX = 4.0
# resolution="auto" makes the median kernel span this many texels (its shortest semi-axis): the
# threshold measured for pressure forces within 2% of the pairwise sums (docs/FIELD_SOLVER.md,
# section 6), in steps of AUTO_RESOLUTION_STEP texels, at most AUTO_RESOLUTION_MAX (then with a
# warning). The laminar viscosity's fields need more: AUTO_VISCOUS_KERNEL_TEXELS, the threshold
# measured for a channel flow's velocity within 1% of the analytic on both UV maps at the study's
# 2000 particles (the stretched map's 1.28% at 16, 0.78% at 20: docs/FIELD_SOLVER.md), in viscous scenes.
AUTO_KERNEL_TEXELS = 10.0
AUTO_VISCOUS_KERNEL_TEXELS = 20.0
AUTO_RESOLUTION_STEP = 64
AUTO_RESOLUTION_MAX = 4096

@wp.struct
class FieldGridArrays:
    """The grid as kernels see it; see :class:`FieldGrid`."""

    resolution: int
    texel_island: wp.array2d(dtype=wp.int32)
    texel_point: wp.array2d(dtype=wp.vec3)
    texel_normal: wp.array2d(dtype=wp.vec3)
    face_texel_uv: wp.array2d(dtype=wp.vec2)
    face_jacobian: wp.array(dtype=Surface.mat32)
    face_metric: wp.array(dtype=wp.mat22)
    face_island: wp.array(dtype=wp.int32)
    face_footprint: wp.array(dtype=float)


@dataclass(frozen=True, eq=False)
class FieldGrid:
    """The grid of the field maps over a parameterisation (the bake UVs or the solver's own atlas),
    and that parameterisation in the grid's units.

    Attributes:
        resolution: R, texels along each side of every field.
        uv_origin: UV of the grid's lower-left corner, shape (2,), float64.
        uv_size: Side of the grid in UV units (1 for UVs in [0, 1]^2, before the band).
        arrays: Device arrays, a :class:`FieldGridArrays`:
            texel_island: UV chart of each texel, shape (R, R), int32; -1 where no chart is
            within FIELD_PAD_TEXELS. texel_point: the surface point each texel shows (its
            chart's face, extended flat past the chart's border), shape (R, R), wp.vec3.
            texel_normal: the normal of that face, shape (R, R), wp.vec3.
            face_texel_uv: each face corner in texel coordinates, shape (F, 3), wp.vec2.
            face_jacobian: J = dP/d(x, y) per face in texel coordinates, shape (F,), mat32
            [simulation units per texel]. face_metric: G = J^T J, shape (F,), wp.mat22.
            face_island: chart of each face, shape (F,), int32; -1 for faces without UV area.
            face_footprint: radius, in h, of the metric ellipse of texels a splat from each face
            visits, shape (F,), float32 (1 with the metric distance).
        island_count: Number of UV charts.
        host_face_island: ``face_island`` on the host, shape (F,), int64.
        host_face_metric: ``face_metric`` on the host, shape (F, 2, 2), float64.
        host_face_texel_uv: ``face_texel_uv`` on the host, shape (F, 3, 2), float64.
        host_face_uvs: The parameterisation, UV per face corner, shape (F, 3, 2), float64.
    """

    resolution: int
    uv_origin: np.ndarray
    uv_size: float
    arrays: FieldGridArrays
    island_count: int
    host_face_island: np.ndarray
    host_face_metric: np.ndarray
    host_face_texel_uv: np.ndarray
    host_face_uvs: np.ndarray

    @staticmethod
    def build(surface: Surface, face_uvs: np.ndarray, resolution: int, h: float, *, surface_distance: bool) -> FieldGrid:
        """The grid of side ``resolution`` over the parameterisation ``face_uvs`` (F, 3, 2) of
        ``surface``, for kernels of radius ``h``; with ``surface_distance`` the footprints hold
        the 3D ball of radius h."""
        device = surface.device
        uvs = np.asarray(face_uvs, dtype=np.float64)
        corners = surface.host_points[surface.host_faces]
        band = FIELD_PAD_TEXELS + 1
        lower = np.minimum(uvs.reshape(-1, 2).min(axis=0), 0.0)
        upper = np.maximum(uvs.reshape(-1, 2).max(axis=0), 1.0)
        # the band is FIELD_PAD_TEXELS texels of the final grid on each side
        uv_size = float((upper - lower).max()) * resolution / (resolution - 2 * band)
        uv_origin = lower - band * uv_size / resolution
        grid_uvs = (uvs - uv_origin) / uv_size  # [0, 1]^2 over the grid, v up
        texel_uvs = np.stack([grid_uvs[..., 0] * resolution - 0.5, (1.0 - grid_uvs[..., 1]) * resolution - 0.5], axis=-1)
        jacobian = uv_jacobians(corners, texel_uvs)
        metric = uv_metrics(jacobian)

        live = np.abs(np.linalg.det(metric)) > 0.0
        live &= np.any(surface.host_face_normal != 0.0, axis=1)
        face_island = uv_islands(surface.host_faces, uvs, live)
        island_count = int(face_island.max() + 1) if live.any() else 0

        texel_map = build_texel_map(grid_uvs, resolution, padding=FIELD_PAD_TEXELS, device=device)
        source = texel_map.pad_source
        texel_face = np.full(resolution * resolution, -1, dtype=np.int64)
        texel_face[source >= 0] = texel_map.texel_face.numpy()[source[source >= 0]]
        texel_island = np.where(texel_face >= 0, face_island[np.maximum(texel_face, 0)], -1)
        texel_point = _texel_points(texel_face, texel_uvs, corners, resolution)
        footprint = _footprints(surface, metric, face_island, h) if surface_distance else np.ones(len(metric))
        arrays = FieldGridArrays()
        arrays.resolution = resolution
        arrays.texel_island = wp.array(texel_island.reshape(resolution, resolution), dtype=wp.int32, device=device)
        arrays.texel_point = wp.array(texel_point.reshape(resolution, resolution, 3), dtype=wp.vec3, device=device)
        texel_normal = np.zeros((resolution * resolution, 3))
        texel_normal[texel_face >= 0] = surface.host_face_normal[texel_face[texel_face >= 0]]
        arrays.texel_normal = wp.array(texel_normal.reshape(resolution, resolution, 3), dtype=wp.vec3, device=device)
        arrays.face_texel_uv = wp.array(texel_uvs, dtype=wp.vec2, device=device)
        arrays.face_jacobian = wp.array(jacobian, dtype=Surface.mat32, device=device)
        arrays.face_metric = wp.array(metric, dtype=wp.mat22, device=device)
        arrays.face_island = wp.array(face_island, dtype=wp.int32, device=device)
        arrays.face_footprint = wp.array(footprint, dtype=float, device=device)
        return FieldGrid(resolution=resolution, uv_origin=uv_origin, uv_size=uv_size, arrays=arrays,
                         island_count=island_count, host_face_island=face_island, host_face_metric=metric,
                         host_face_texel_uv=texel_uvs, host_face_uvs=uvs)

    def kernel_axes_texels(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Per face with UV area, the shortest and longest semi-axis of a kernel's ellipse
        [texels]: h over the square roots of the largest and smallest eigenvalues of G."""
        eigen = np.linalg.eigvalsh(self.host_face_metric[self.host_face_island >= 0])
        return h / np.sqrt(eigen[:, 1]), h / np.sqrt(np.maximum(eigen[:, 0], 1e-300))


def uv_stretch(surface: Surface, face_uvs: np.ndarray) -> float:
    """How unevenly ``face_uvs`` stretch the surface: the ratio of the axes of a kernel's ellipse
    (sqrt of the ratio of the eigenvalues of G), on the worst 1% of the area; inf when some
    walkable face has no UV area."""
    walkable = surface.walkable_faces
    corners = surface.host_points[surface.host_faces[walkable]]
    jacobian = uv_jacobians(corners, np.asarray(face_uvs, dtype=np.float64)[walkable])
    eigen = np.linalg.eigvalsh(uv_metrics(jacobian))
    if len(eigen) == 0:
        return 1.0
    ratio = np.sqrt(eigen[:, 1] / np.maximum(eigen[:, 0], 1e-300))
    order = np.argsort(ratio)
    area = np.cumsum(surface.host_face_area[walkable][order])
    return float(ratio[order][np.searchsorted(area, 0.99 * area[-1])])


def kernel_texels_needed(viscous: bool) -> float:
    """Texels a kernel's shortest semi-axis must span for the forces a scene uses: the pressure's
    AUTO_KERNEL_TEXELS, or AUTO_VISCOUS_KERNEL_TEXELS with a laminar viscosity."""
    return AUTO_VISCOUS_KERNEL_TEXELS if viscous else AUTO_KERNEL_TEXELS


def auto_resolution(surface: Surface, face_uvs: np.ndarray, h: float, kernel_texels: float = AUTO_KERNEL_TEXELS) -> int:
    """The field resolution at which the median kernel over the faces with UV area spans
    ``kernel_texels`` texels (:func:`kernel_texels_needed`), in steps of AUTO_RESOLUTION_STEP, at
    most AUTO_RESOLUTION_MAX.

    A kernel's shortest semi-axis is :math:`h / \\sqrt{\\lambda_{max}(G)}` texels with G in texel units
    (:meth:`FieldGrid.kernel_axes_texels`); :meth:`FieldGrid.build` puts R - 2 (FIELD_PAD_TEXELS + 1)
    texels across the parameterisation's extent e, so it is (R - 2 band) h / (e \\sqrt{\\lambda_{max}(G_{uv})}),
    with :math:`G_{uv}` the metric per UV unit: linear in R. h falls as one over the square root
    of the particle count, so the resolution grows with it."""
    uvs = np.asarray(face_uvs, dtype=np.float64)
    metric = uv_metrics(uv_jacobians(surface.host_points[surface.host_faces], uvs))
    live = (np.abs(np.linalg.det(metric)) > 0.0) & np.any(surface.host_face_normal != 0.0, axis=1)
    if not live.any():
        return AUTO_RESOLUTION_STEP
    corners = uvs.reshape(-1, 2)
    extent = float((np.maximum(corners.max(axis=0), 1.0) - np.minimum(corners.min(axis=0), 0.0)).max())
    per_texel = float(np.median(h / (extent * np.sqrt(np.linalg.eigvalsh(metric[live])[:, 1]))))
    band = FIELD_PAD_TEXELS + 1
    steps = math.ceil((kernel_texels / per_texel + 2 * band) / AUTO_RESOLUTION_STEP)
    return int(min(max(steps, 1) * AUTO_RESOLUTION_STEP, AUTO_RESOLUTION_MAX))


def vertices_split_within_charts(surface: Surface, face_uvs: np.ndarray) -> int:
    """How many vertices ``face_uvs`` place at more than two UV points of one chart, like a UV
    sphere's poles (a point per triangle of the fan). A particle near such a vertex has
    neighbours at all of those points, and the seam fold gives it one image per chart."""
    corners = surface.host_faces.reshape(-1)
    uvs = np.asarray(face_uvs, dtype=np.float64)
    live = np.abs(uv_areas(uvs)) > 0.0
    island = np.repeat(uv_islands(surface.host_faces, uvs, live), 3)
    uv = np.round(np.asarray(face_uvs, dtype=np.float64).reshape(-1, 2) * 1.0e6)
    places = np.unique(np.column_stack([corners, island, uv])[island >= 0], axis=0)
    _, copies = np.unique(places[:, :2], axis=0, return_counts=True)
    return int((copies > 2).sum())


def _footprints(surface: Surface, metric: np.ndarray, face_island: np.ndarray, h: float) -> np.ndarray:
    """Per face f, the radius in h of the metric ellipse about a point of f that holds every
    point of its chart within h in 3D: 1/c with c^2 the smallest eigenvalue of G_f^-1 G_g over
    the faces g of the chart within h of f (the UV distance per 3D distance grows by 1/c there)."""
    faces = surface.host_faces
    corners = surface.host_points[faces]
    centroid = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centroid[:, None], axis=2).max(axis=1)
    live = face_island >= 0
    shrink = np.ones(len(faces))
    pairs = cKDTree(centroid).query_pairs(h + 2.0 * radius.max(), output_type="ndarray")
    if len(pairs):
        f, g = pairs[:, 0], pairs[:, 1]
        near = np.linalg.norm(centroid[f] - centroid[g], axis=1) < h + radius[f] + radius[g]
        f, g = f[near], g[near]
        same = live[f] & live[g] & (face_island[f] == face_island[g])
        f, g = np.concatenate([f[same], g[same]]), np.concatenate([g[same], f[same]])
        ratio = np.linalg.solve(metric[f], metric[g])  # G_f^-1 G_g, eigenvalues real and positive
        half_trace = 0.5 * (ratio[:, 0, 0] + ratio[:, 1, 1])
        det = np.linalg.det(ratio)
        smallest = half_trace - np.sqrt(np.maximum(half_trace**2 - det, 0.0))
        np.minimum.at(shrink, f, np.maximum(smallest, 0.0))
    return np.minimum(FOOTPRINT_MARGIN / np.sqrt(np.maximum(shrink, FOOTPRINT_MARGIN**2 / FOOTPRINT_MAX**2)), FOOTPRINT_MAX)


def _texel_points(texel_face: np.ndarray, texel_uvs: np.ndarray, corners: np.ndarray, resolution: int) -> np.ndarray:
    """Surface point each labelled texel's centre shows, its face's plane extended past the face."""
    points = np.zeros((len(texel_face), 3))
    labelled = np.flatnonzero(texel_face >= 0)
    face = texel_face[labelled]
    centre = np.stack([labelled % resolution, labelled // resolution], axis=1).astype(np.float64)
    a, b, c = texel_uvs[face, 0], texel_uvs[face, 1], texel_uvs[face, 2]

    def cross(p, q):
        return p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]

    det = cross(b - a, c - a)
    ok = np.abs(det) > 0.0
    beta = np.where(ok, cross(centre - a, c - a) / np.where(ok, det, 1.0), 0.0)
    gamma = np.where(ok, cross(b - a, centre - a) / np.where(ok, det, 1.0), 0.0)
    bary = np.stack([1.0 - beta - gamma, beta, gamma], axis=1)
    points[labelled] = np.einsum("nk,nkd->nd", bary, corners[face])
    return points


@wp.struct
class SeamFoldArrays:
    """The seams as the fold kernel sees them; see :class:`SeamFolds`."""

    edge_face: wp.array2d(dtype=wp.int32)
    edge_end: wp.array2d(dtype=wp.vec3)
    edge_apex: wp.array2d(dtype=wp.vec3)
    edge_uv: wp.array3d(dtype=wp.vec2)
    face_start: wp.array(dtype=wp.int32)
    face_edges: wp.array(dtype=wp.int32)


@dataclass(frozen=True, eq=False)
class SeamFolds:
    """The seam edges of the grid's parameterisation, and for each face the seams a particle on it
    may be near.

    Attributes:
        edge_count: S, seam edges.
        arrays: Device arrays, a :class:`SeamFoldArrays`: edge_face, the two faces of each seam,
            shape (S, 2), int32; edge_end, its two 3D end points, shape (S, 2), wp.vec3;
            edge_apex, the corner of each of the two faces opposite the seam, shape (S, 2),
            wp.vec3; edge_uv, the two end points in texel coordinates of each side's chart, shape
            (S, 2, 2), wp.vec2 (side, end); face_start (F + 1,) and face_edges: per face, the seams within h of some
            point of the face (CSR), int32.
    """

    edge_count: int
    arrays: SeamFoldArrays

    @staticmethod
    def build(surface: Surface, grid: FieldGrid, h: float) -> SeamFolds:
        faces = surface.host_faces
        points = surface.host_points
        seams = seam_edges(faces, surface.face_adjacent.numpy().astype(np.int64), grid.host_face_uvs)
        face_a, corner, face_b = seams[:, 0], seams[:, 1], seams[:, 2]
        end0 = faces[face_a, (corner + 1) % 3]
        end1 = faces[face_a, (corner + 2) % 3]
        apex_a = faces[face_a, corner]
        on_edge = (faces[face_b] == end0[:, None]) | (faces[face_b] == end1[:, None])
        apex_b = faces[face_b][~on_edge]
        texel_uv = grid.host_face_texel_uv
        corner_b0 = np.argmax(faces[face_b] == end0[:, None], axis=1)
        corner_b1 = np.argmax(faces[face_b] == end1[:, None], axis=1)
        edge_uv = np.stack([
            np.stack([texel_uv[face_a, (corner + 1) % 3], texel_uv[face_a, (corner + 2) % 3]], axis=1),
            np.stack([texel_uv[face_b, corner_b0], texel_uv[face_b, corner_b1]], axis=1),
        ], axis=1)
        # faces within h of an edge: centroid within h + face radius of the segment
        centroid = points[faces].mean(axis=1)
        face_radius = np.linalg.norm(points[faces] - centroid[:, None], axis=2).max(axis=1)
        p0, p1 = points[end0], points[end1]
        middle = 0.5 * (p0 + p1)
        reach = 0.5 * np.linalg.norm(p1 - p0, axis=1) + h + face_radius.max()
        tree = cKDTree(centroid)
        lists: list[list[int]] = [[] for _ in range(len(faces))]
        for e, near in enumerate(tree.query_ball_point(middle, reach)):
            near = np.asarray(near, dtype=np.int64)
            if len(near) == 0:
                continue
            gap = segment_distance(centroid[near], p0[e], p1[e])
            for f in near[gap < h + face_radius[near]]:
                lists[f].append(e)
        start = np.zeros(len(faces) + 1, dtype=np.int32)
        start[1:] = np.cumsum([len(edges) for edges in lists])
        flat = np.array([e for edges in lists for e in edges], dtype=np.int32)
        device = surface.device
        arrays = SeamFoldArrays()
        arrays.edge_face = wp.array(np.stack([face_a, face_b], axis=1).astype(np.int32), dtype=wp.int32, device=device)
        arrays.edge_end = wp.array(np.stack([p0, p1], axis=1), dtype=wp.vec3, device=device)
        arrays.edge_apex = wp.array(np.stack([points[apex_a], points[apex_b]], axis=1), dtype=wp.vec3, device=device)
        arrays.edge_uv = wp.array(edge_uv, dtype=wp.vec2, device=device)
        arrays.face_start = wp.array(start, dtype=wp.int32, device=device)
        arrays.face_edges = wp.array(flat if len(flat) else np.zeros(1, np.int32), dtype=wp.int32, device=device)
        return SeamFolds(edge_count=len(seams), arrays=arrays)


def segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point x (N, 3) to the segment from a to b, shape (N,)."""
    d = b - a
    t = np.clip((x - a) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * d), axis=1)
