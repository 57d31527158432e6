"""Read a mesh file into welded triangles with per-corner UVs, parts and materials.

This is the first stage of the data path: ``load_mesh`` turns an OBJ (with its MTL and textures), PLY,
OFF, STL, GLB or GLTF file into a :class:`MeshData`, which ``Surface.from_mesh`` builds on.

Geometry. Files are read with ``trimesh.load_scene(..., process=False)`` so that trimesh neither merges
nor drops anything; a scene is flattened by applying each geometry node's world transform, and every
geometry node becomes one part. trimesh triangulates quads and n-gons on load. Vertices are then welded
by position alone (within ``WELD_TOLERANCE`` of the bounding-box diagonal), across UV and normal seams,
so that faces sharing an edge on the surface share its two points. Zero-area faces are kept: dropping
them would renumber faces, and the code downstream handles them.

UV policy. ``face_uvs`` is the bake target, so each surface point needs a texel of its own:

- The file's UVs are used as they are when every corner lies in [0, 1] give or take ``UV_TOLERANCE``
  (0.06). Real assets overshoot slightly (spot's UVs run from -0.052 to 1.0007), and clamping them
  would distort their charts.
- Otherwise, that is when the file has no UVs, some parts lack them, they span no area (every
  corner on a line or at a point, so no texel falls inside a UV triangle), or they run well outside
  [0, 1] and so tile the texture (BoxTextured.glb's run to 6), a fresh atlas is computed with
  :func:`flowtex.uv.unwrap_uvs` over the whole mesh, ``uvs_generated`` is set and a note says why. The file's
  UVs are kept in ``source_face_uvs`` so the asset's own texture can still be sampled.
- Overlapping or mirrored islands in the file's UVs are used as given, with a note naming the first
  few faces: flowtex bakes each texel from its point on the 3D surface, so a mirrored island bakes
  correctly, and where islands overlap one face (the lowest index) takes the shared texels.

Topology. Faces with the same three points as an earlier face are dropped (one of each is kept), and
a note says so; edges shared by three or more faces (non-manifold) are kept, with a note: the
surface treats them as walls.

UVs follow the OBJ convention, v = 0 at the bottom row of the image; trimesh converts glTF's
top-down v to it on load.
"""

import io
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import PIL.Image
import scipy.sparse
import scipy.sparse.csgraph
import scipy.spatial
import trimesh
from trimesh.visual.material import PBRMaterial, SimpleMaterial, color_image

from flowtex.errors import FlowtexError
from flowtex.udim import FIRST_TILE, TILE_TOKEN, UdimLayout, read_tile_set, single_tile_layout, udim_layout
from flowtex.uv import uv_areas, uv_islands, xatlas_unwrap

MESH_FORMATS = {".obj": "OBJ", ".ply": "PLY", ".off": "OFF", ".stl": "STL", ".glb": "GLB", ".gltf": "GLTF"}
"""File extensions load_mesh reads, with the format name used in messages."""

WELD_TOLERANCE = 1e-6
"""Points closer than this fraction of the bounding-box diagonal are merged into one."""

UV_TOLERANCE = 0.06
"""How far outside [0, 1] a file's UV corner may lie and still be baked into as it is."""

MAX_COORDINATE = 1e18
"""Largest coordinate a vertex may have: the surface is stored in float32, where squared lengths of
larger values overflow."""

UV_CHECK_RESOLUTION = 256
"""Side of the grid whose texel centres are tested for overlapping UV triangles: coarse enough to be
quick, fine enough to catch any overlap that would cost a visible part of a bake."""

MIN_UV_AREA = 1e-12
"""Total UV area, as a fraction of the texture's, at or below which a file's UVs count as spanning
none (every corner on a line or at a point, or every chart collapsed): about a millionth of one
texel of a 1024-square texture."""

NOTE_FACE_COUNT = 5
"""How many faces a note names before it says "..."."""

DEGENERATE_AREA_FRACTION = 1.0e-12
"""A face whose area is below this fraction of (bounding-box diagonal)^2 carries no fluid: the surface
leaves it out of its adjacency, so particles walk straight past it (the capsule's 200 pole slivers),
and the notes count the edges it will treat as walls with the same threshold."""



@dataclass(frozen=True)
class Material:
    """The colour a part of the mesh carries before any fluid reaches it.

    Attributes:
        name: The material's name in the file, or ``"default"`` where the file gives none.
        base_color: RGBA in [0, 1] as the file states it (glTF baseColorFactor, MTL Kd);
            (1, 1, 1, 1) when the file states none. It multiplies ``base_texture``.
        base_texture: The asset's colour texture (glTF baseColorTexture, MTL map_Kd) in mode RGB,
            or RGBA where it has transparency; a UDIM set of them, {tile: image}, where one was
            named ``name.<UDIM>.png`` (an MTL's map_Kd, or :func:`with_base_texture`); None when
            the material has no texture.
    """

    name: str
    base_color: tuple[float, float, float, float]
    base_texture: PIL.Image.Image | dict[int, PIL.Image.Image] | None


DEFAULT_MATERIAL = Material(name="default", base_color=(1.0, 1.0, 1.0, 1.0), base_texture=None)
"""The material of a part whose file gives none, such as a PLY or an OBJ without an MTL."""


@dataclass(frozen=True)
class MeshData:
    """A triangle mesh as read from one file, welded, with the UVs to bake into.

    Attributes:
        points: Vertex positions, shape (V, 3), float64, in the file's units with node transforms
            applied. Coincident positions are merged even across UV and normal seams, so faces that
            share an edge on the surface share its points; vertices no face uses are dropped, and the
            rest keep the file's order.
        faces: Triangles, shape (F, 3), int32, indices into ``points``. Quads and n-gons come
            triangulated; zero-area triangles are kept.
        face_uvs: UV of each face corner to bake into, shape (F, 3, 2), float64: the file's UVs, or
            an xatlas atlas in [0, 1] when ``uvs_generated``.
        source_face_uvs: The file's own UV of each face corner, shape (F, 3, 2), float64, for
            sampling the materials' base textures; NaN on faces of parts without UVs; None when no
            part has UVs.
        face_part: Part of each face, shape (F,), int32, index into ``part_names``.
        part_names: One name per geometry node of the file (one in all for a single mesh).
        face_material: Material of each face, shape (F,), int32, index into ``materials``.
        materials: The distinct materials of the file's parts.
        uvs_generated: Whether ``face_uvs`` is a fresh xatlas atlas rather than the file's UVs.
        udim: The UDIM tiles ``face_uvs`` lie on, when the bake writes one image per tile; None
            for one image of the [0, 1] square.
        notes: Sentences for the user about what loading changed or could not use.
        source: The file the mesh was read from.
    """

    points: np.ndarray
    faces: np.ndarray
    face_uvs: np.ndarray
    source_face_uvs: np.ndarray | None
    face_part: np.ndarray
    part_names: tuple[str, ...]
    face_material: np.ndarray
    materials: tuple[Material, ...]
    uvs_generated: bool
    notes: tuple[str, ...]
    source: Path
    udim: UdimLayout | None = None

    @property
    def tile_count(self) -> int:
        """Images a map has per frame: one per UDIM tile, else one."""
        return 1 if self.udim is None else len(self.udim.tiles)


class _Part(NamedTuple):
    """One geometry node of the file, already in world space."""

    name: str
    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (m, 3) int64 into vertices
    corner_uvs: np.ndarray | None  # (m, 3, 2) float64
    material: trimesh.visual.material.Material | None
    has_colors: bool


def load_mesh(path: str | os.PathLike, *, udim: bool | None = None) -> MeshData:
    """Read a mesh file, weld its vertices and choose the UVs to bake into.

    Args:
        path: An OBJ, PLY, OFF, STL, GLB or GLTF file. An OBJ's MTL and textures, and a GLTF's
            buffers and images, are looked up beside it.
        udim: Bake one image per UDIM tile: None (automatic) when the file's UVs lie on tiles
            beyond 1001; True also for UVs in [0, 1] (tile 1001 alone); False never.

    Returns:
        The welded mesh; see the module docstring for how its UVs are chosen.

    Raises:
        FlowtexError: The file is missing, unreadable, empty or of an unknown format; trimesh
            cannot parse it; it is a point cloud or has no faces, or none with any area; or its
            faces use vertices with NaN, infinite or huge (beyond ``MAX_COORDINATE``) coordinates.
    """
    path = Path(path)
    scene = _read_scene(path)
    parts = _flatten(scene, path)
    notes = []

    vertex_offsets = np.cumsum([0] + [len(part.vertices) for part in parts])
    vertices = np.concatenate([part.vertices for part in parts])
    corner_vertices = np.concatenate([part.faces + offset for part, offset in zip(parts, vertex_offsets)])
    used_vertices = vertices[np.unique(corner_vertices)]
    nonfinite = ~np.isfinite(used_vertices).all(axis=1)
    if nonfinite.any():
        raise FlowtexError(
            f"{path}: {nonfinite.sum()} vertices have NaN or infinite coordinates; "
            "fix or remove them and re-export the mesh"
        )
    largest = np.abs(used_vertices).max()
    if largest > MAX_COORDINATE:
        raise FlowtexError(
            f"{path}: a vertex coordinate reaches {largest:.3g}, beyond the {MAX_COORDINATE:.0e} that 32-bit "
            "arithmetic on the surface can hold; scale the mesh down or remove stray vertices"
        )
    points, faces = _weld(vertices, corner_vertices)
    has_area = _has_area(points, faces)
    if not has_area.any():
        raise FlowtexError(
            f"{path}: all {len(faces)} faces have zero area (their corners coincide or lie on a line); "
            "flowtex needs a surface to pour onto"
        )

    part_face_counts = [len(part.faces) for part in parts]
    face_part = np.repeat(np.arange(len(parts), dtype=np.int32), part_face_counts)
    materials, part_material = _distinct_materials(parts, path.parent)
    face_material = part_material[face_part]
    source_face_uvs = _source_face_uvs(parts)

    # Notes number triangles from 0 as trimesh reads them (the file's order for a triangle mesh; a
    # polygon's triangles follow all the first triangles), counting duplicates that are dropped.
    file_face = np.flatnonzero(_first_of_each_point_set(faces))
    if len(file_face) < len(faces):
        dropped = np.setdiff1d(np.arange(len(faces)), file_face)
        notes.append(
            f"{path.name}: dropped {_count(len(dropped), 'duplicate face')}, each with the same three points as "
            f"an earlier face ({_face_list(dropped)}); one of each is kept"
        )
        faces, face_part, face_material = faces[file_face], face_part[file_face], face_material[file_face]
        source_face_uvs = None if source_face_uvs is None else source_face_uvs[file_face]
    nonmanifold = _nonmanifold_edge_count(faces[has_area[file_face]])
    if nonmanifold:
        notes.append(
            f"{path.name}: {_count(nonmanifold, 'edge')} shared by three or more faces (non-manifold); the "
            "mesh is kept and the fluid treats such edges as walls"
        )
    if path.suffix.lower() == ".obj" and materials == (DEFAULT_MATERIAL,) and _names_mtllib(path):
        notes.append(
            f"{path.name} names a material library that could not be read: using a plain white material"
        )
    notes.extend(
        f"{path.name}: the vertex or face colours of part '{part.name}' are ignored; "
        "flowtex takes colours from materials"
        for part in parts
        if part.has_colors
    )

    reason = _why_uvs_unusable(source_face_uvs, parts, path)
    layout = None
    if reason is not None and udim is not False and source_face_uvs is not None and np.isfinite(source_face_uvs).all():
        layout, udim_reason = _udim_tiles(source_face_uvs, file_face, path)
        if layout is not None:
            reason = None
            notes.append(f"{path.name}: UVs on {len(layout.tiles)} UDIM tiles "
                         f"({', '.join(map(str, layout.tiles))}): one image per tile and frame")
        elif udim_reason:
            reason = f"{reason}; not UDIM tiles: {udim_reason}"
    elif reason is None and udim:
        layout = single_tile_layout(len(faces))
    if reason is None:
        face_uvs = source_face_uvs
        if layout is None or layout.tiles == (FIRST_TILE,):
            # UVs on several tiles were checked for overlaps tile by tile above
            notes.extend(_uv_layout_notes(faces, face_uvs, file_face, path))
    else:
        face_uvs, chart_count = xatlas_unwrap(points, faces)
        # xatlas charts in float32 and leaves out slivers it finds degenerate: a face the surface
        # keeps (it has area) must have UVs to bake into
        unmapped = has_area[file_face] & ~np.isfinite(face_uvs).all(axis=(1, 2))
        if unmapped.any():
            raise FlowtexError(
                f"{path}: xatlas could not unwrap {_count(int(unmapped.sum()), 'face')} of {len(faces)} "
                f"({_face_list(file_face[unmapped])}), slivers too thin for it to chart; give the mesh UVs of "
                "its own or remove those faces"
            )
        kept = "" if source_face_uvs is None else "; its own UVs are kept for sampling its texture"
        notes.append(f"{reason}: unwrapped with xatlas into {_count(chart_count, 'chart')}{kept}")

    return MeshData(
        points=points,
        faces=faces.astype(np.int32),
        face_uvs=face_uvs,
        source_face_uvs=source_face_uvs,
        face_part=face_part,
        part_names=tuple(part.name for part in parts),
        face_material=face_material,
        materials=materials,
        uvs_generated=reason is not None,
        notes=tuple(notes),
        source=path,
        udim=layout,
    )


def with_base_texture(mesh: MeshData, path: str | os.PathLike) -> MeshData:
    """``mesh`` with the image at ``path`` as every material's base texture, for an asset whose
    texture no material names (an OBJ without its MTL, say). It is read in the file's own UVs. A
    name with ``<UDIM>`` in it (``albedo.<UDIM>.png``) reads the UDIM set of that name, one image
    per tile, each face reading its own tile's.

    Raises:
        FlowtexError: The image (or a tile's) cannot be read, a UDIM name matches no files, or
            the mesh has no UVs of its own to read it in.
    """
    path = Path(path)
    if mesh.source_face_uvs is None:
        raise FlowtexError(f"{mesh.source.name} has no UVs of its own, so the base texture {path.name} has no "
                           "place on it; export the mesh with the UVs the texture was painted in")
    texture = read_tile_set(path, _read_texture) if TILE_TOKEN in path.name else _read_texture(path)
    return replace(mesh, materials=tuple(replace(m, base_texture=texture) for m in mesh.materials))


def _read_texture(path: Path) -> PIL.Image.Image:
    """A colour texture file in mode RGB, or RGBA where it has transparency."""
    try:
        with PIL.Image.open(path) as image:
            return image.convert("RGBA" if image.has_transparency_data else "RGB")
    except (OSError, ValueError, PIL.Image.DecompressionBombError) as error:
        raise FlowtexError(f"{path}: cannot be read as an image ({error}); pass a PNG or JPEG file") from None


def _udim_tiles(face_uvs: np.ndarray, file_face: np.ndarray, path: Path) -> tuple[UdimLayout | None, str]:
    """The UDIM layout of UVs that leave [0, 1], or None and why not ("" when they lie on tile 1001
    alone, which is no reason to bake tiles): faces over a tile edge repeat a texture, and
    triangles overlapping on a tile would share texels, so both get an atlas instead."""
    if np.abs(uv_areas(face_uvs)).sum() <= MIN_UV_AREA:
        return None, ""  # UVs at a point or on a line are no tiles, wherever they lie
    layout, why_not = udim_layout(face_uvs)
    if layout is None:
        return None, why_not
    if layout.tiles == (FIRST_TILE,):
        return None, ""
    # every tile at the overlap check's resolution, stacked as the bake stacks them
    resolution = UV_CHECK_RESOLUTION * len(layout.tiles)
    texels, pairs = _overlapping_uv_faces(layout.stacked_uvs(face_uvs), resolution)
    if texels:
        a, b = file_face[pairs[0]]
        return None, (f"UV triangles overlap on a tile ({_count(texels, 'texel')} claimed twice or more, "
                      f"first triangles {a} and {b})")
    return layout, ""


def _read_scene(path: Path) -> trimesh.Scene:
    """Check the path and parse the file with trimesh, turning every failure into a FlowtexError."""
    if not path.exists():
        raise FlowtexError(f"{path}: file not found; check the path")
    if not path.is_file():
        raise FlowtexError(f"{path}: is not a file; pass the mesh file itself")
    format_name = MESH_FORMATS.get(path.suffix.lower())
    if format_name is None:
        format_text = f"unknown mesh format '{path.suffix}'" if path.suffix else "no file extension to tell its format"
        raise FlowtexError(f"{path}: {format_text}; use OBJ, PLY, OFF, STL, GLB or GLTF")
    if path.stat().st_size == 0:
        raise FlowtexError(f"{path}: file is empty; re-export the mesh")
    try:
        with path.open("rb") as file:
            file.read(1)
    except OSError as error:
        raise FlowtexError(f"{path}: cannot be read ({error.strerror}); check its permissions") from None
    source, options = path, {}
    if format_name == "OBJ":
        # Without split_objects an OBJ's `o` objects that share a material would become one part.
        options = {"split_objects": True, "resolver": _MtlResolver(path)}
        text = _as_utf8(path.read_bytes())
        if text is not None:
            source = io.BytesIO(text)
    try:
        return trimesh.load_scene(source, file_type=format_name.lower(), process=False, **options)
    except Exception as error:
        detail = " ".join(str(error).split()) or type(error).__name__
        raise FlowtexError(
            f"{path}: trimesh could not read it as {format_name} ({detail}); check it is a valid "
            f"{format_name} file or re-export it"
        ) from error


def _as_utf8(data: bytes) -> bytes | None:
    """Text that is not UTF-8, read as Latin-1 (every byte is a character) and encoded as UTF-8;
    None when it already is UTF-8. Exporters write Latin-1 comments and names, which trimesh
    would otherwise hand to charset-normalizer, an optional package of its."""
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1").encode("utf-8")
    return None


MTL_UDIM_KEY = "flowtex_map_kd_udim"
"""What an MTL's ``map_Kd`` line naming a UDIM set is renamed to before trimesh reads it: trimesh
can open one image alone and forgets the name it failed on, but keeps the words of keys it doesn't
know in the material's kwargs."""


class _MtlResolver(trimesh.resolvers.FilePathResolver):
    """Finds an OBJ's material libraries beside it, as trimesh does, and hands them over as UTF-8,
    with each ``map_Kd`` that names a UDIM set renamed to ``MTL_UDIM_KEY``."""

    def get(self, name: str) -> bytes:
        data = super().get(name)
        if not name.lower().endswith(".mtl"):
            return data
        text = (_as_utf8(data) or data).decode("utf-8")
        return "\n".join(_renamed_udim_map(line) for line in text.splitlines()).encode("utf-8")


def _renamed_udim_map(mtl_line: str) -> str:
    """An MTL line, with its ``map_Kd`` keyword renamed to ``MTL_UDIM_KEY`` where it names a UDIM set."""
    words = mtl_line.split(None, 1)
    if len(words) == 2 and words[0].lower() == "map_kd" and TILE_TOKEN in words[1]:
        return f"{MTL_UDIM_KEY} {words[1]}"
    return mtl_line


def _flatten(scene: trimesh.Scene, path: Path) -> list[_Part]:
    """One part per geometry node that has faces, its vertices moved into world space."""
    # Point clouds and paths are geometry too, but have no faces to carry fluid.
    nodes = [
        node
        for node in scene.graph.nodes_geometry
        if len(getattr(scene.geometry[scene.graph[node][1]], "faces", ()))
    ]
    if not nodes:
        vertex_count = sum(
            len(getattr(scene.geometry[scene.graph[node][1]], "vertices", ())) for node in scene.graph.nodes_geometry
        )
        if vertex_count:
            raise FlowtexError(
                f"{path}: has no faces, only {vertex_count} vertices (a point cloud); flowtex needs a surface "
                "mesh of triangles or polygons"
            )
        raise FlowtexError(f"{path}: has no faces and no vertices; re-export the mesh")
    geometry_node_counts = {}
    for node in nodes:
        geometry_name = scene.graph[node][1]
        geometry_node_counts[geometry_name] = geometry_node_counts.get(geometry_name, 0) + 1

    parts = []
    for node in nodes:
        transform, geometry_name = scene.graph[node]
        mesh = scene.geometry[geometry_name]
        faces = np.asarray(mesh.faces, dtype=np.int64)
        if faces.min() < 0 or faces.max() >= len(mesh.vertices):
            raise FlowtexError(
                f"{path}: a face of '{geometry_name}' refers to a vertex that does not exist; "
                "re-export the mesh"
            )
        visual = mesh.visual
        uv = getattr(visual, "uv", None)
        has_uvs = uv is not None and len(uv) == len(mesh.vertices)
        corner_uvs = np.asarray(uv, np.float64)[faces] if has_uvs else None
        if np.linalg.det(transform[:3, :3]) < 0:
            # A mirroring transform turns faces inside out; reversing their corners turns them back.
            faces = faces[:, ::-1]
            corner_uvs = None if corner_uvs is None else corner_uvs[:, ::-1]
        # An instanced geometry appears under several nodes; the node tells its copies apart.
        instanced = geometry_node_counts[geometry_name] > 1
        parts.append(
            _Part(
                name=f"{geometry_name} ({node})" if instanced else geometry_name,
                vertices=trimesh.transform_points(np.asarray(mesh.vertices, np.float64), transform),
                faces=faces,
                corner_uvs=corner_uvs,
                material=getattr(visual, "material", None),
                has_colors=getattr(visual, "kind", None) in ("vertex", "face"),
            )
        )
    return parts


def _weld(vertices: np.ndarray, corner_vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices and drop unused ones.

    Args:
        vertices: Positions, shape (n, 3), float64.
        corner_vertices: Triangles, shape (F, 3), int, indices into ``vertices``.

    Returns:
        ``(points, faces)``: the welded positions, shape (V, 3), float64, in the order their first
        vertex has in ``vertices``, and the triangles, shape (F, 3), int64, indices into ``points``.
    """
    used = np.unique(corner_vertices)
    positions = vertices[used]
    tolerance = WELD_TOLERANCE * np.linalg.norm(np.ptp(positions, axis=0))
    # Merging exact copies first keeps the pair search small where many vertices share a position
    # (a UV sphere's poles, a seam crossed by many charts).
    unique_positions, unique_of_position = np.unique(positions, axis=0, return_inverse=True)
    pairs = scipy.spatial.cKDTree(unique_positions).query_pairs(tolerance, output_type="ndarray")
    adjacency = scipy.sparse.coo_matrix(
        (np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])),
        shape=(len(unique_positions), len(unique_positions)),
    )
    _, cluster_of_unique = scipy.sparse.csgraph.connected_components(adjacency, directed=False)
    cluster_of_position = cluster_of_unique[unique_of_position.reshape(-1)]

    _, first_position, cluster_index = np.unique(cluster_of_position, return_index=True, return_inverse=True)
    order = np.argsort(first_position)
    point_of_cluster = np.empty_like(order)
    point_of_cluster[order] = np.arange(len(order))
    point_of_position = point_of_cluster[cluster_index.reshape(-1)]
    return positions[first_position[order]], point_of_position[np.searchsorted(used, corner_vertices)]


def _has_area(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Whether each face has an area the surface can carry fluid on, shape (F,), bool."""
    corners = points[faces]
    double_area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    diagonal = np.linalg.norm(np.ptp(points, axis=0))
    return double_area > 2.0 * DEGENERATE_AREA_FRACTION * diagonal**2


def _first_of_each_point_set(faces: np.ndarray) -> np.ndarray:
    """Whether each face is the first with its three points (in any order or winding), shape (F,), bool."""
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    kept = np.zeros(len(faces), dtype=bool)
    kept[first] = True
    return kept


def _count(count: int, thing: str) -> str:
    return f"{count} {thing}{'s' * (count != 1)}"


def _face_list(faces: np.ndarray) -> str:
    """The first few triangle numbers of a sorted list, for a note: "triangles 3, 4 and 20 more"."""
    shown = ", ".join(str(f) for f in faces[:NOTE_FACE_COUNT])
    more = f" and {len(faces) - NOTE_FACE_COUNT} more" if len(faces) > NOTE_FACE_COUNT else ""
    return f"triangle{'s' * (len(faces) > 1)} {shown}{more}"


def _nonmanifold_edge_count(faces: np.ndarray) -> int:
    """Edges shared by three or more of ``faces`` (pass those with area: slivers are left out of the
    surface's adjacency too)."""
    edges = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts > 2))


def _uv_layout_notes(faces: np.ndarray, face_uvs: np.ndarray, file_face: np.ndarray, path: Path) -> list[str]:
    """Notes on mirrored and overlapping UV triangles of the file's UVs, naming the first faces.

    Args:
        faces: Triangles, shape (F, 3), int, into the welded points.
        face_uvs: UV per corner, shape (F, 3, 2), finite.
        file_face: Each face's number as read, before duplicates were dropped, shape (F,), int.
        path: The mesh file, for the notes.
    """
    notes = []
    unaffected = "the bake stays correct: flowtex bakes each texel from its point on the 3D surface"
    signed_area = uv_areas(face_uvs)
    mirrored = signed_area < 0.0
    if mirrored.any():
        island = uv_islands(faces, face_uvs)
        island_mirrored = np.bincount(island, weights=mirrored) == np.bincount(island, weights=signed_area != 0.0)
        whole = np.unique(island[mirrored & island_mirrored[island]])
        folded = int(np.sum(mirrored & ~island_mirrored[island]))
        parts = [_count(len(whole), "whole island") if len(whole) else "",
                 f"{_count(folded, 'face')} in islands that run the other way" if folded else ""]
        where = " and ".join(p for p in parts if p)
        notes.append(
            f"{path.name}: mirrored UVs on {_count(int(mirrored.sum()), 'face')} ({where}), whose UV triangles "
            f"wind against their 3D faces; {unaffected}"
        )
    texels, pairs = _overlapping_uv_faces(face_uvs, UV_CHECK_RESOLUTION)
    if texels:
        shown = ", ".join(f"{a} and {b}" for a, b in file_face[pairs[:NOTE_FACE_COUNT]])
        more = f" and {len(pairs) - NOTE_FACE_COUNT} more pairs" if len(pairs) > NOTE_FACE_COUNT else ""
        notes.append(
            f"{path.name}: UV triangles of different faces overlap ({_count(texels, 'texel')} of "
            f"{UV_CHECK_RESOLUTION}x{UV_CHECK_RESOLUTION} claimed twice or more): triangles {shown}{more}; "
            f"{unaffected}, and where islands overlap one face takes the shared texels"
        )
    return notes


def _overlapping_uv_faces(face_uvs: np.ndarray, resolution: int) -> tuple[int, np.ndarray]:
    """Texel centres of a ``resolution``-square grid over [0, 1]^2 that lie inside two or more faces' UV
    triangles.

    A centre counts as inside when it is at least a thousandth of a texel from every edge, so faces
    that merely share an edge do not overlap.

    Returns:
        The number of such texels, and the pairs of faces (the two lowest face indices at each such
        texel), shape (P, 2), int64, sorted and distinct.
    """
    uv = np.asarray(face_uvs, np.float64) * resolution
    a, b, c = uv[:, 0], uv[:, 1], uv[:, 2]
    double_area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    # texel centres sit at k + 0.5; each face is tried on the centres inside its bounding box
    low = np.clip(np.ceil(uv.min(axis=1) - 0.5), 0, resolution).astype(np.int64)
    high = np.clip(np.floor(uv.max(axis=1) - 0.5), -1, resolution - 1).astype(np.int64)
    size = np.maximum(high - low + 1, 0)
    live = np.flatnonzero((np.abs(double_area) > 1e-9) & (size[:, 0] > 0) & (size[:, 1] > 0))
    claims = []
    # bounded batches keep memory flat however many centres the faces' boxes hold
    box_counts = size[live, 0] * size[live, 1]
    batch_of = np.cumsum(box_counts) // (1 << 20)
    for batch in np.unique(batch_of):
        chosen = live[batch_of == batch]
        counts = size[chosen, 0] * size[chosen, 1]
        face = np.repeat(chosen, counts)
        offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        x = low[face, 0] + offset % size[face, 0]
        y = low[face, 1] + offset // size[face, 0]
        p = np.stack([x + 0.5, y + 0.5], axis=1)
        inside = np.ones(len(face), dtype=bool)
        for start, end in ((a, b), (b, c), (c, a)):
            edge = end[face] - start[face]
            # signed distance of p from the edge, positive on the triangle's side
            side = edge[:, 0] * (p[:, 1] - start[face, 1]) - edge[:, 1] * (p[:, 0] - start[face, 0])
            distance = side * np.sign(double_area[face]) / np.maximum(np.linalg.norm(edge, axis=1), 1e-300)
            inside &= distance > 1e-3
        claims.append(np.stack([y[inside] * resolution + x[inside], face[inside]], axis=1))
    claims = np.concatenate(claims) if claims else np.zeros((0, 2), dtype=np.int64)
    claims = claims[np.lexsort((claims[:, 1], claims[:, 0]))]
    _, first, count = np.unique(claims[:, 0], return_index=True, return_counts=True)
    shared = first[count > 1]
    pairs = np.unique(np.stack([claims[shared, 1], claims[shared + 1, 1]], axis=1), axis=0)
    return len(shared), pairs


def _distinct_materials(parts: list[_Part], folder: Path) -> tuple[tuple[Material, ...], np.ndarray]:
    """The distinct materials of the parts, and each part's index into them, shape (parts,), int32.
    An MTL's UDIM texture sets are read from ``folder``, the OBJ's.

    Materials count as one when what flowtex keeps of them (name, base colour, texture pixels) is
    equal, so an OBJ's placeholder materials and a GLB's copies of one material come out once.
    """
    materials = []
    index_of_content = {}
    # Parts often share one trimesh material object; converting it once avoids copying its texture.
    index_of_source = {}
    part_material = np.empty(len(parts), dtype=np.int32)
    for part_index, part in enumerate(parts):
        source = id(part.material)
        if source not in index_of_source:
            material = _convert_material(part.material, f"material_{len(materials)}", folder)
            content = (material.name, material.base_color, _texture_key(material.base_texture))
            if content not in index_of_content:
                index_of_content[content] = len(materials)
                materials.append(material)
            index_of_source[source] = index_of_content[content]
        part_material[part_index] = index_of_source[source]
    return tuple(materials), part_material


def _texture_key(texture: PIL.Image.Image | dict[int, PIL.Image.Image] | None) -> tuple | None:
    """What tells textures apart by their pixels (a UDIM set's by its tiles')."""
    if isinstance(texture, dict):
        return tuple((tile, _texture_key(image)) for tile, image in texture.items())
    return None if texture is None else (texture.mode, texture.size, hash(texture.tobytes()))


def _convert_material(material: trimesh.visual.material.Material | None, fallback_name: str,
                      folder: Path) -> Material:
    """Keep what flowtex needs of a trimesh material: its name, base colour and colour texture
    (for an MTL's ``map_Kd`` naming a UDIM set, that set, read from ``folder``)."""
    if isinstance(material, PBRMaterial):
        factor = material.baseColorFactor
        base_color = (1.0, 1.0, 1.0, 1.0) if factor is None else tuple(float(c) / 255.0 for c in factor)
        texture = material.baseColorTexture
    elif isinstance(material, SimpleMaterial) and not _is_placeholder(material):
        # The MTL's Kd as written; SimpleMaterial.diffuse would round it to uint8 and invents a grey
        # when the MTL has no Kd.
        kd = np.atleast_1d(np.asarray(material.kwargs.get("kd", 1.0), dtype=np.float64))
        rgb = kd[:3] if len(kd) >= 3 else np.repeat(kd[0], 3)
        base_color = (*(float(c) for c in rgb), 1.0)
        tile_set = material.kwargs.get(MTL_UDIM_KEY)
        # trimesh keeps a key's words; the line's file name is those words rejoined
        texture = material.image if tile_set is None else read_tile_set(folder / " ".join(tile_set), _read_texture)
    else:
        return DEFAULT_MATERIAL
    if isinstance(texture, PIL.Image.Image):
        texture = texture.convert("RGBA" if texture.has_transparency_data else "RGB")
    return Material(name=material.name or fallback_name, base_color=base_color, base_texture=texture)


def _is_placeholder(material: SimpleMaterial) -> bool:
    """Whether this is the 2x2 grey image trimesh attaches to an OBJ with UVs but no MTL material."""
    image = material.image
    return (
        image is not None
        and image.size == (2, 2)
        and np.array_equal(np.asarray(image), np.asarray(color_image()))
    )


def _names_mtllib(path: Path) -> bool:
    """Whether an OBJ file has an `mtllib` line, i.e. expects materials trimesh may have failed to find."""
    with path.open("rb") as file:
        return any(line.lstrip().startswith(b"mtllib") for line in file)


def _source_face_uvs(parts: list[_Part]) -> np.ndarray | None:
    """The file's UV per face corner, shape (F, 3, 2), NaN on parts without UVs; None if no part has any."""
    if all(part.corner_uvs is None for part in parts):
        return None
    return np.concatenate(
        [
            np.full((len(part.faces), 3, 2), np.nan) if part.corner_uvs is None else part.corner_uvs
            for part in parts
        ]
    )


def _why_uvs_unusable(source_face_uvs: np.ndarray | None, parts: list[_Part], path: Path) -> str | None:
    """Why the file's UVs can't be baked into, as the start of a note; None when they can."""
    if source_face_uvs is None:
        return f"{path.name} has no UVs"
    missing = [repr(part.name) for part in parts if part.corner_uvs is None]
    if missing:
        return f"{path.name}: {len(missing)} of {len(parts)} parts have no UVs ({', '.join(missing)})"
    if not np.isfinite(source_face_uvs).all():
        return f"{path.name} has NaN or infinite UVs"
    low, high = source_face_uvs.min(axis=(0, 1)), source_face_uvs.max(axis=(0, 1))
    if np.abs(uv_areas(source_face_uvs)).sum() <= MIN_UV_AREA:
        return f"{path.name} has UVs that span no area (all on a line or at a point), which no texel falls inside"
    if (low < -UV_TOLERANCE).any() or (high > 1.0 + UV_TOLERANCE).any():
        return (
            f"{path.name} has UVs outside [0, 1] (u {low[0]:.3g}..{high[0]:.3g}, "
            f"v {low[1]:.3g}..{high[1]:.3g}), which repeat the texture instead of giving each point "
            "a texel of its own"
        )
    return None


def write_obj(mesh: MeshData, path: str | os.PathLike) -> None:
    """Writes the welded mesh with its bake UVs as an OBJ, atomically.

    The bake's textures belong to ``mesh.face_uvs``; when those were generated, this file is
    the asset they fit. Identical per-corner UVs share one ``vt`` line.
    """
    from flowtex.images import write_atomically

    uvs, corner_uv = np.unique(mesh.face_uvs.reshape(-1, 2), axis=0, return_inverse=True)
    corner_uv = corner_uv.reshape(-1, 3) + 1
    corners = mesh.faces + 1
    lines = [f"# flowtex bake UVs of {mesh.source.name}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.points]
    lines += [f"vt {u:.9g} {v:.9g}" for u, v in uvs]
    lines += [f"f {a}/{ta} {b}/{tb} {c}/{tc}" for (a, b, c), (ta, tb, tc) in zip(corners, corner_uv)]
    text = "\n".join(lines) + "\n"
    write_atomically(Path(path), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
