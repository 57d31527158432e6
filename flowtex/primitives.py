"""Meshes flowtex makes itself, with clean UVs: for samples, tests and benchmarks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flowtex.mesh_io import DEFAULT_MATERIAL, MeshData


def _mesh(name: str, points: np.ndarray, faces: np.ndarray, face_uvs: np.ndarray) -> MeshData:
    return MeshData(
        points=points.astype(np.float64),
        faces=faces.astype(np.int32),
        face_uvs=face_uvs.astype(np.float64),
        source_face_uvs=None,
        face_part=np.zeros(len(faces), dtype=np.int32),
        part_names=(name,),
        face_material=np.zeros(len(faces), dtype=np.int32),
        materials=(DEFAULT_MATERIAL,),
        uvs_generated=False,
        notes=(),
        source=Path(f"<{name}>"),
    )


def uv_sphere(radius: float = 1.0, segments: int = 32, rings: int = 16) -> MeshData:
    """A latitude-longitude sphere, Y up, with Blender's UV layout: u around, v from pole to pole.

    The UV map has a seam along the meridian u = 0 = 1; the pole rows are triangle fans. With
    the defaults, 32 x 16, it has 960 faces; Blender's default UV sphere.
    """
    theta = np.linspace(0.0, np.pi, rings + 1)  # from the north pole
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring_points = [np.array([[0.0, radius, 0.0]])]
    for t in theta[1:-1]:
        ring_points.append(np.stack([radius * np.sin(t) * np.cos(phi[:-1]), np.full(segments, radius * np.cos(t)),
                                     -radius * np.sin(t) * np.sin(phi[:-1])], axis=1))
    ring_points.append(np.array([[0.0, -radius, 0.0]]))
    points = np.concatenate(ring_points)

    def vertex(ring: int, segment: int) -> int:
        if ring == 0:
            return 0
        if ring == rings:
            return len(points) - 1
        return 1 + (ring - 1) * segments + segment % segments

    faces, uvs = [], []
    for ring in range(rings):
        v_top, v_bottom = 1.0 - ring / rings, 1.0 - (ring + 1) / rings
        for s in range(segments):
            u_left, u_right = s / segments, (s + 1) / segments
            a, b = (vertex(ring, s), (u_left, v_top)), (vertex(ring, s + 1), (u_right, v_top))
            c, d = (vertex(ring + 1, s), (u_left, v_bottom)), (vertex(ring + 1, s + 1), (u_right, v_bottom))
            if ring == 0:
                a = (a[0], (0.5 * (u_left + u_right), v_top))
                triangles = [(a, c, d)]
            elif ring == rings - 1:
                c = (c[0], (0.5 * (u_left + u_right), v_bottom))
                triangles = [(a, c, b)]
            else:
                triangles = [(a, c, d), (a, d, b)]
            for triangle in triangles:
                faces.append([corner[0] for corner in triangle])
                uvs.append([corner[1] for corner in triangle])
    return _mesh("uv_sphere", points, np.array(faces), np.array(uvs))


def plane(size: float = 1.0, divisions: int = 32, *, upright: bool = True) -> MeshData:
    """A square of ``divisions`` x ``divisions`` quads, each split in two, UVs filling [0,1]^2.

    Upright (the default) it stands in the XY plane, facing +Z, so gravity along -Y runs down it;
    otherwise it lies in the XZ plane facing +Y.
    """
    n = divisions + 1
    s, t = np.meshgrid(np.linspace(0.0, 1.0, n), np.linspace(0.0, 1.0, n), indexing="xy")
    s, t = s.ravel(), t.ravel()
    if upright:
        points = np.stack([(s - 0.5) * size, (t - 0.5) * size, np.zeros_like(s)], axis=1)
    else:
        points = np.stack([(s - 0.5) * size, np.zeros_like(s), (0.5 - t) * size], axis=1)
    index = np.arange(n * n).reshape(n, n)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
    uv = np.stack([s, t], axis=1)
    return _mesh("plane", points, faces, uv[faces])
