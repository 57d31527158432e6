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
    mesh = rectangle(size, size, divisions, divisions)
    if not upright:
        x, y = mesh.points[:, 0], mesh.points[:, 1]
        mesh.points[:] = np.stack([x, np.zeros_like(x), -y], axis=1)
    return mesh


def rectangle(width: float, height: float, divisions_x: int, divisions_y: int) -> MeshData:
    """An upright rectangle in the XY plane facing +Z, centred on the origin: ``divisions_x`` x
    ``divisions_y`` quads, each split in two along the diagonal from its lower left corner; UVs
    fill [0,1]^2 (stretched when it is not square)."""
    s, t = np.meshgrid(np.linspace(0.0, 1.0, divisions_x + 1), np.linspace(0.0, 1.0, divisions_y + 1), indexing="xy")
    s, t = s.ravel(), t.ravel()
    points = np.stack([(s - 0.5) * width, (t - 0.5) * height, np.zeros_like(s)], axis=1)
    index = np.arange(len(s)).reshape(divisions_y + 1, divisions_x + 1)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
    uv = np.stack([s, t], axis=1)
    return _mesh("rectangle", points, faces, uv[faces])


def torus(major_radius: float = 1.0, minor_radius: float = 0.4, segments: int = 48, rings: int = 24) -> MeshData:
    """A torus about the Y axis: ``segments`` around the axis, ``rings`` around the tube.

    The point at angles (phi around the axis, theta around the tube) is
    ((R + r cos theta) cos phi, r sin theta, -(R + r cos theta) sin phi); u = phi / 2 pi,
    v = theta / 2 pi, so the UVs have two seams, phi = 0 and theta = 0 (the outer equator).
    """
    phi = 2.0 * np.pi * np.arange(segments) / segments
    theta = 2.0 * np.pi * np.arange(rings) / rings
    p, t = np.meshgrid(phi, theta, indexing="xy")
    rho = major_radius + minor_radius * np.cos(t)
    points = np.stack([rho * np.cos(p), minor_radius * np.sin(t), -rho * np.sin(p)], axis=-1).reshape(-1, 3)
    ring, segment = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    ring, segment = ring.ravel(), segment.ravel()

    def corner(dr: int, ds: int) -> tuple[np.ndarray, np.ndarray]:
        vertex = ((ring + dr) % rings) * segments + (segment + ds) % segments
        return vertex, np.stack([(segment + ds) / segments, (ring + dr) / rings], axis=1)

    (a, uv_a), (b, uv_b), (c, uv_c), (d, uv_d) = corner(0, 0), corner(0, 1), corner(1, 0), corner(1, 1)
    faces = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
    uvs = np.concatenate([np.stack([uv_a, uv_b, uv_d], axis=1), np.stack([uv_a, uv_d, uv_c], axis=1)])
    return _mesh("torus", points, faces, uvs)


def sph_letters_mask(size: int = 512, *, stroke: float = 0.045) -> "PIL.Image.Image":
    """The letters "SPH" in white on black, a mask of obstacles in the UVs of :func:`plane` (the
    paper's Figure 4), drawn with round strokes so the fluid slides off every corner.

    The letters fill u in [0.12, 0.88] and v in [0.08, 0.44] of the square, the lower part, so
    fluid poured over the upper half runs into them (row 0 of the image is v = 1). ``stroke`` is
    the pen's width in UV units.
    """
    from PIL import Image, ImageDraw

    image = Image.new("L", (size, size), 0)
    draw = ImageDraw.Draw(image)
    pen = max(1, round(stroke * size))

    def px(u: float, v: float) -> tuple[float, float]:
        return u * size, (1.0 - v) * size

    def line(*uv: tuple[float, float]) -> None:
        draw.line([px(u, v) for u, v in uv], fill=255, width=pen, joint="curve")
        for u, v in (uv[0], uv[-1]):  # round caps
            x, y = px(u, v)
            draw.ellipse([x - pen / 2, y - pen / 2, x + pen / 2, y + pen / 2], fill=255)

    def arc(u0: float, v0: float, u1: float, v1: float, start: float, end: float) -> None:
        (x0, y1), (x1, y0) = px(u0, v0), px(u1, v1)
        # Pillow lays a wide arc inside its box: grow the box by half the pen to centre it
        grow = pen / 2.0
        draw.arc([x0 - grow, y0 - grow, x1 + grow, y1 + grow], start, end, fill=255, width=pen)

    bottom, top, middle = 0.08, 0.44, 0.26
    half = (top - bottom) / 4.0
    # S: two rings meeting at the middle, the upper open at the lower right, the lower at the
    # upper left (angles run clockwise from 3 o'clock, as Pillow draws them)
    arc(0.12, middle, 0.30, top, 90.0, 330.0)
    arc(0.12, bottom, 0.30, middle, 270.0, 150.0 + 360.0)
    # P: a stem and a bowl
    line((0.40, bottom + 0.01), (0.40, top - 0.01))
    line((0.40, top - 0.01), (0.47, top - 0.01))
    line((0.40, middle + 0.01), (0.47, middle + 0.01))
    arc(0.47 - half, middle + 0.01, 0.47 + half, top - 0.01, 270.0, 90.0)
    # H: two stems and a bar
    line((0.66, bottom + 0.01), (0.66, top - 0.01))
    line((0.86, bottom + 0.01), (0.86, top - 0.01))
    line((0.66, middle), (0.86, middle))
    return image
