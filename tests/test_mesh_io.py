import functools
import os
import sys
from pathlib import Path

import numpy as np
import PIL.Image
import pytest
import trimesh
from trimesh.transformations import translation_matrix

from flowtex.errors import FlowtexError
from flowtex.mesh_io import DEFAULT_MATERIAL, UV_TOLERANCE, load_mesh
from flowtex.texels import bake_texel_uvs
from flowtex.uv import unwrap_uvs


TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


def edge_face_counts(faces: np.ndarray) -> np.ndarray:
    """How many face sides lie on each distinct undirected edge, shape (edges,), int."""
    edges = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def euler_characteristic(mesh) -> int:
    return len(mesh.points) - len(edge_face_counts(mesh.faces)) + len(mesh.faces)


def face_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    corners = points[faces]
    edge_a, edge_b = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    return 0.5 * np.linalg.norm(np.cross(edge_a, edge_b), axis=-1)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@functools.cache
def load_shared(folder: Path, name: str):
    """Each shared mesh is loaded once per session: the atlas of camelhead takes seconds."""
    return load_mesh(folder / name)


# ---------------------------------------------------------------- meshes written by the tests


def test_quads_and_ngons_are_triangulated(tmp_path):
    obj = write(
        tmp_path / "shapes.obj",
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"  # unit square
        "v 3 0 0\nv 4 0 0\nv 4.5 1 0\nv 3.5 2 0\nv 2.5 1 0\n"  # pentagon
        "f 1 2 3 4\nf 5 6 7 8 9\n",
    )
    mesh = load_mesh(obj)
    assert mesh.faces.shape == (2 + 3, 3)
    assert mesh.faces.dtype == np.int32
    pentagon_area = face_areas(mesh.points, mesh.faces[2:]).sum()
    assert face_areas(mesh.points, mesh.faces[:2]).sum() == pytest.approx(1.0)
    assert pentagon_area == pytest.approx(2.5)  # shoelace formula on the five corners


def test_obj_texture_named_with_a_space_is_attached(tmp_path):
    PIL.Image.new("RGB", (8, 4), (10, 200, 30)).save(tmp_path / "checker uv.png")
    write(tmp_path / "my quad.mtl", "newmtl painted\nKd 0.5 0.25 1.0\nmap_Kd checker uv.png\n")
    obj = write(
        tmp_path / "my quad.obj",
        "mtllib my quad.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl painted\nf 1/1 2/2 3/3 4/4\n",
    )
    mesh = load_mesh(obj)
    (material,) = mesh.materials
    assert material.name == "painted"
    assert material.base_color == pytest.approx((0.5, 0.25, 1.0, 1.0))
    assert material.base_texture.size == (8, 4)
    assert material.base_texture.getpixel((0, 0)) == (10, 200, 30)
    assert not mesh.uvs_generated
    assert mesh.notes == ()


def test_seams_are_welded_and_corner_uvs_survive(tmp_path):
    # Two triangles sharing the edge (1,0,0)-(0,1,0), written with separate vertices as a UV seam is.
    obj = write(
        tmp_path / "seam.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0.0 0.0\nvt 0.4 0.0\nvt 0.0 0.4\nvt 0.6 0.6\nvt 1.0 0.6\nvt 0.6 1.0\n"
        "f 1/1 2/2 3/3\nf 4/4 5/5 6/6\n",
    )
    mesh = load_mesh(obj)
    assert len(mesh.points) == 4
    assert sorted(edge_face_counts(mesh.faces)) == [1, 1, 1, 1, 2]
    np.testing.assert_allclose(
        mesh.face_uvs, [[[0.0, 0.0], [0.4, 0.0], [0.0, 0.4]], [[0.6, 0.6], [1.0, 0.6], [0.6, 1.0]]]
    )
    np.testing.assert_array_equal(mesh.source_face_uvs, mesh.face_uvs)


def test_weld_tolerance_is_relative_to_the_bounding_box(tmp_path):
    # Diagonal 1000 * sqrt(2): a 1e-7 gap is far below the tolerance, a 1e-1 gap far above it.
    obj = write(
        tmp_path / "big.obj",
        "v 0 0 0\nv 1000 0 0\nv 0 1000 0\n"
        "v 1000.0000001 0 0\nv 1000 1000 0\nv 0 1000.1 0\n"
        "f 1 2 3\nf 4 5 6\n",
    )
    mesh = load_mesh(obj)
    assert len(mesh.points) == 5


def test_points_keep_the_file_order_when_nothing_is_merged(tmp_path):
    off = write(
        tmp_path / "tetra.off",
        "OFF\n5 4 0\n0 0 1\n0 0 0\n1 0 0\n7 7 7\n0 1 0\n3 1 2 4\n3 1 0 2\n3 2 0 4\n3 4 0 1\n",
    )
    mesh = load_mesh(off)
    # The unused vertex (7, 7, 7) is dropped; the others keep their order.
    np.testing.assert_array_equal(mesh.points, [[0, 0, 1], [0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(mesh.faces, [[1, 2, 3], [1, 0, 2], [2, 0, 3], [3, 0, 1]])


def test_degenerate_faces_are_kept(tmp_path):
    obj = write(
        tmp_path / "slivers.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nv 0 0 0\n"
        "f 1 2 3\nf 1 2 4\nf 1 5 3\n",  # a proper triangle, a collinear one, one with two coincident corners
    )
    mesh = load_mesh(obj)
    assert len(mesh.faces) == 3
    np.testing.assert_allclose(face_areas(mesh.points, mesh.faces), [0.5, 0.0, 0.0])
    assert mesh.faces[2, 0] == mesh.faces[2, 1]


def test_stl_triangle_soup_welds_into_a_closed_mesh(tmp_path):
    stl = tmp_path / "box.stl"
    trimesh.creation.box().export(stl)
    mesh = load_mesh(stl)
    assert len(mesh.points) == 8
    assert set(edge_face_counts(mesh.faces)) == {2}


def test_mesh_without_uvs_gets_an_atlas_and_a_note(tmp_path):
    ply = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=2).export(ply)
    mesh = load_mesh(ply)
    assert mesh.uvs_generated
    assert mesh.source_face_uvs is None
    assert mesh.face_uvs.shape == (len(mesh.faces), 3, 2)
    assert mesh.face_uvs.min() >= 0.0 and mesh.face_uvs.max() <= 1.0
    assert mesh.materials == (DEFAULT_MATERIAL,)
    (note,) = mesh.notes
    assert "sphere.ply has no UVs" in note and "charts" in note


def test_uvs_slightly_outside_the_unit_square_are_used_as_they_are(tmp_path):
    obj = write(
        tmp_path / "overshoot.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt -0.05 -0.05\nvt 1.05 0.0\nvt 0.0 1.05\nf 1/1 2/2 3/3\n",
    )
    mesh = load_mesh(obj)
    assert not mesh.uvs_generated
    np.testing.assert_allclose(mesh.face_uvs[0], [[-0.05, -0.05], [1.05, 0.0], [0.0, 1.05]])


SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


@pytest.mark.parametrize("uvs", [
    "vt 0.5 0.5\nvt 0.5 0.5\nvt 0.5 0.5\nvt 0.5 0.5\n",  # every corner at one point
    "vt 0.1 0.1\nvt 0.4 0.4\nvt 0.7 0.7\nvt 0.9 0.9\n",  # every corner on one line
])
def test_uvs_that_span_no_area_are_unwrapped_with_a_note(tmp_path, uvs):
    obj = write(tmp_path / "flat.obj", SQUARE + uvs + "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    mesh = load_mesh(obj)
    assert mesh.uvs_generated
    (note,) = mesh.notes
    assert note.startswith("flat.obj has UVs that span no area") and "unwrapped with xatlas into 1 chart;" in note
    edge_u, edge_v = mesh.face_uvs[:, 1] - mesh.face_uvs[:, 0], mesh.face_uvs[:, 2] - mesh.face_uvs[:, 0]
    assert np.all(np.abs(edge_u[:, 0] * edge_v[:, 1] - edge_u[:, 1] * edge_v[:, 0]) > 0.0)


def test_tiling_uvs_get_an_atlas_and_are_kept_as_source(tmp_path):
    obj = write(
        tmp_path / "tiled.obj",
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 3 0\nvt 3 3\nvt 0 3\nf 1/1 2/2 3/3 4/4\n",
    )
    mesh = load_mesh(obj)
    assert mesh.uvs_generated
    assert mesh.face_uvs.min() >= 0.0 and mesh.face_uvs.max() <= 1.0
    assert mesh.source_face_uvs.max() == pytest.approx(3.0)
    assert any("outside [0, 1]" in note for note in mesh.notes)


def test_unwrap_uvs_keeps_face_order(tmp_path):
    # xatlas flattens with little distortion, so each face's UV triangle has the shape of the 3D one;
    # a face given another face's UVs would not.
    sphere = trimesh.creation.icosphere(subdivisions=3)
    sphere.vertices *= [1.0, 1.5, 0.7]
    face_uvs = unwrap_uvs(sphere.vertices, sphere.faces)
    assert face_uvs.shape == (len(sphere.faces), 3, 2)

    def normalised_edge_lengths(corners):
        lengths = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
        return lengths / lengths.sum(axis=1, keepdims=True)

    mismatch = normalised_edge_lengths(face_uvs) - normalised_edge_lengths(sphere.triangles)
    mismatch = np.abs(mismatch).max(axis=1)
    assert np.quantile(mismatch, 0.9) < 0.05


@pytest.mark.parametrize("scale", [1e-9, 1e12])
def test_unwrap_uvs_is_the_same_at_any_size_and_place(scale):
    # xatlas loops forever on float32 overflow, and its charts depend on the mesh's size
    torus = trimesh.creation.torus(1.0, 0.3)
    face_uvs = unwrap_uvs(torus.vertices, torus.faces)
    moved = unwrap_uvs(torus.vertices * scale + 5.0 * scale, torus.faces)
    np.testing.assert_allclose(moved, face_uvs, atol=1e-4)


def two_box_scene(tmp_path, right_transform) -> Path:
    """A GLB of a red box moved to x = -2 and a blue box placed by right_transform."""
    scene = trimesh.Scene()
    for name, color, transform in [
        ("left", [255, 0, 0, 255], translation_matrix([-2.0, 0.0, 0.0])),
        ("right", [0, 0, 255, 255], right_transform),
    ]:
        box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
        box.visual = trimesh.visual.TextureVisuals(
            material=trimesh.visual.material.PBRMaterial(name=f"{name}_paint", baseColorFactor=color)
        )
        scene.add_geometry(box, node_name=name, geom_name=f"{name}_box", transform=transform)
    path = tmp_path / "two boxes.glb"
    scene.export(path)
    return path


def test_scene_nodes_become_parts_with_their_transforms_and_materials(tmp_path):
    mesh = load_mesh(two_box_scene(tmp_path, translation_matrix([3.0, 0.0, 5.0])))
    assert sorted(mesh.part_names) == ["left_box", "right_box"]
    assert sorted(material.name for material in mesh.materials) == ["left_paint", "right_paint"]
    expected = [("left_box", [-2, 0, 0], (1, 0, 0, 1)), ("right_box", [3, 0, 5], (0, 0, 1, 1))]
    for part, center, color in expected:
        in_part = mesh.face_part == mesh.part_names.index(part)
        assert in_part.sum() == 12
        part_points = mesh.points[np.unique(mesh.faces[in_part])]
        np.testing.assert_allclose(part_points.mean(axis=0), center, atol=1e-9)
        (material_index,) = np.unique(mesh.face_material[in_part])
        assert mesh.materials[material_index].base_color == pytest.approx(color)
    # The boxes have no UVs, so both share one atlas.
    assert mesh.uvs_generated and mesh.source_face_uvs is None


def test_gltf_with_separate_buffers_loads_like_glb(tmp_path):
    glb = load_mesh(two_box_scene(tmp_path, translation_matrix([3.0, 0.0, 5.0])))
    for name, data in trimesh.load_scene(tmp_path / "two boxes.glb").export(file_type="gltf").items():
        (tmp_path / name).write_bytes(data)
    gltf = load_mesh(tmp_path / "model.gltf")
    assert sorted(gltf.part_names) == sorted(glb.part_names)
    assert len(gltf.materials) == 2
    np.testing.assert_allclose(np.sort(gltf.points, axis=0), np.sort(glb.points, axis=0))


def test_obj_objects_become_parts_sharing_their_material(tmp_path):
    write(tmp_path / "pair.mtl", "newmtl clay\nKd 0.8 0.6 0.4\n")
    obj = write(
        tmp_path / "pair.obj",
        f"mtllib pair.mtl\n{TRIANGLE}v 5 0 0\nv 6 0 0\nv 5 1 0\n"
        "usemtl clay\no first\nf 1 2 3\no second\nf 4 5 6\n",
    )
    mesh = load_mesh(obj)
    assert sorted(mesh.part_names) == ["first", "second"]
    assert [material.name for material in mesh.materials] == ["clay"]
    np.testing.assert_array_equal(mesh.face_material, [0, 0])


def test_mirroring_transform_keeps_faces_facing_out(tmp_path):
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0]) @ translation_matrix([-3.0, 0.0, 0.0])
    mesh = load_mesh(two_box_scene(tmp_path, mirror))
    for part_index in range(2):
        box = trimesh.Trimesh(mesh.points, mesh.faces[mesh.face_part == part_index])
        assert box.volume == pytest.approx(1.0)


def test_parts_without_uvs_leave_nan_source_uvs_and_get_an_atlas(tmp_path):
    scene = trimesh.Scene()
    mapped = trimesh.creation.box()
    mapped.visual = trimesh.visual.TextureVisuals(uv=np.full((len(mapped.vertices), 2), 0.5))
    scene.add_geometry(mapped, geom_name="mapped")
    scene.add_geometry(trimesh.creation.box(), geom_name="bare", transform=translation_matrix([4, 0, 0]))
    path = tmp_path / "half mapped.glb"
    scene.export(path)
    mesh = load_mesh(path)
    bare = mesh.face_part == mesh.part_names.index("bare")
    assert np.isnan(mesh.source_face_uvs[bare]).all()
    np.testing.assert_allclose(mesh.source_face_uvs[~bare], 0.5)
    assert mesh.uvs_generated and np.isfinite(mesh.face_uvs).all()
    assert any("'bare'" in note and "no UVs" in note for note in mesh.notes)


def test_instanced_geometry_gives_one_part_per_node(tmp_path):
    scene = trimesh.Scene()
    box = trimesh.creation.box()
    for node, x in [("first", 0.0), ("second", 5.0)]:
        scene.add_geometry(box, geom_name="crate", node_name=node, transform=translation_matrix([x, 0, 0]))
    path = tmp_path / "crates.glb"
    scene.export(path)
    mesh = load_mesh(path)
    assert len(mesh.faces) == 24
    assert len(set(mesh.part_names)) == 2
    assert all(name.startswith("crate") for name in mesh.part_names)


def test_obj_whose_mtllib_is_missing_gets_the_default_material_and_a_note(tmp_path):
    obj = write(
        tmp_path / "lost.obj",
        f"mtllib nowhere.mtl\n{TRIANGLE}vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
    )
    mesh = load_mesh(obj)
    assert mesh.materials == (DEFAULT_MATERIAL,)
    assert any("material library" in note for note in mesh.notes)



@pytest.mark.parametrize(
    "name, content, expected",
    [
        ("missing.obj", None, "file not found"),
        ("points.xyz", "0 0 0\n", "unknown mesh format '.xyz'"),
        ("empty.obj", "", "file is empty"),
        ("noformat", "v 0 0 0\n", "no file extension"),
        ("cloud.obj", TRIANGLE, "has no faces, only 3 vertices (a point cloud)"),
        ("cloud.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
         "property float z\nend_header\n0 0 0\n", "has no faces, only 1 vertices (a point cloud)"),
        ("cloud.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "(a point cloud)"),
        ("comments.obj", "# nothing but a comment\n", "has no faces and no vertices"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 0 0\nf 1 2 3\nf 1 4 2\n", "all 2 faces have zero area"),
        ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
        ("inf.off", "OFF\n3 1 0\n0 0 0\ninf 0 0\n0 1 0\n3 0 1 2\n", "NaN or infinite"),
        ("broken.glb", "this is not a glb", "trimesh could not read it as GLB"),
        ("short.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n", "trimesh could not read it as OFF"),
        ("dangling.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
         "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
         "0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n", "refers to a vertex that does not exist"),
    ],
)
def test_bad_input_raises_one_line_error_naming_the_file(tmp_path, name, content, expected):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    with pytest.raises(FlowtexError) as raised:
        load_mesh(path)
    message = str(raised.value)
    assert message.startswith(str(path)) and expected in message
    assert "\n" not in message


def test_folder_instead_of_file_raises(tmp_path):
    with pytest.raises(FlowtexError, match="is not a file"):
        load_mesh(tmp_path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
def test_unreadable_file_raises(tmp_path):
    path = write(tmp_path / "locked.obj", f"{TRIANGLE}f 1 2 3\n")
    path.chmod(0)
    with pytest.raises(FlowtexError, match="cannot be read .*check its permissions"):
        load_mesh(path)


# ---------------------------------------------------------------- meshes that load, with a note

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def test_duplicate_faces_are_dropped_once_each_with_a_note(tmp_path):
    obj = write(
        tmp_path / "doubled.obj",
        f"{QUAD}vt 0 0\nvt 0.5 0\nvt 0.5 0.5\nvt 0 0.5\nvt 1 1\n"
        # triangle 2 repeats 0 rotated, triangle 3 repeats 1 with the other winding and other UVs
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\nf 2/2 3/3 1/1\nf 4/5 3/5 1/5\n",
    )
    mesh = load_mesh(obj)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(mesh.face_uvs[1], [[0, 0], [0.5, 0.5], [0, 0.5]])
    assert mesh.face_part.shape == mesh.face_material.shape == (2,)
    (note,) = mesh.notes
    assert "dropped 2 duplicate faces" in note and "triangles 2, 3" in note


def test_non_manifold_edges_are_kept_with_a_note(tmp_path):
    # three triangles on the edge from (0, 0, 0) to (1, 0, 0), like pages of a book
    off = write(tmp_path / "book.off", "OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n0 -1 0\n3 0 1 2\n3 1 0 3\n3 0 1 4\n")
    mesh = load_mesh(off)
    assert len(mesh.faces) == 3
    assert edge_face_counts(mesh.faces).max() == 3
    assert any("1 edge shared by three or more faces (non-manifold)" in note for note in mesh.notes)


def test_a_sliver_xatlas_cannot_chart_is_refused_in_one_line(tmp_path):
    # found by tests/test_fuzz.py: a triangle with area (1.5e-8 of its diagonal squared, above
    # DEGENERATE_AREA_FRACTION) that xatlas leaves out of every chart, which loaded with NaN UVs
    path = tmp_path / "sliver.obj"
    path.write_text("v 0 0 0\nv 0 1 0\nv 0 2 1.192092896e-07\nf 1 2 3\n")
    with pytest.raises(FlowtexError) as error:
        load_mesh(path)
    message = str(error.value)
    assert len(message.splitlines()) == 1 and message.startswith(str(path))
    assert "xatlas could not unwrap 1 face of 1 (triangle 0)" in message and "UVs of its own" in message


def test_zero_area_slivers_do_not_count_as_non_manifold(shared_meshes):
    mesh = load_shared(shared_meshes, "capsule.obj")
    assert mesh.notes == ()


def test_mirrored_uvs_are_used_with_a_note_counting_the_faces(tmp_path):
    # triangle 1's UVs wind clockwise while its 3D corners wind counter-clockwise about +z
    obj = write(
        tmp_path / "mirrored.obj",
        f"{QUAD}v 2 0 0\nv 2 1 0\nvt 0 0\nvt 0.4 0\nvt 0.4 0.4\nvt 0.9 0\nvt 0.5 0.4\nvt 0.9 0.4\n"
        "f 1/1 2/2 3/3\nf 2/4 5/5 6/6\n",
    )
    mesh = load_mesh(obj)
    assert not mesh.uvs_generated
    (note,) = mesh.notes
    assert note == ("mirrored.obj: mirrored UVs on 1 face (1 whole island), whose UV triangles wind against their "
                    "3D faces; the bake stays correct: flowtex bakes each texel from its point on the 3D surface")


def test_overlapping_uvs_are_used_with_a_note_naming_the_faces(tmp_path):
    # two separate triangles laid on the same UV triangle, and a third apart from both
    obj = write(
        tmp_path / "stacked.obj",
        f"{QUAD}v 5 0 0\nv 6 0 0\nv 5 1 0\nv 9 0 0\nv 10 0 0\nv 9 1 0\n"
        "vt 0 0\nvt 0.5 0\nvt 0 0.5\nvt 0.6 0.6\nvt 0.9 0.6\nvt 0.6 0.9\n"
        "f 5/1 6/2 7/3\nf 1/1 2/2 4/3\nf 8/4 9/5 10/6\n",
    )
    mesh = load_mesh(obj)
    (note,) = mesh.notes
    assert "overlap" in note and "triangles 0 and 1;" in note and "one face takes the shared texels" in note


def test_faces_sharing_edges_in_uv_do_not_overlap(tmp_path):
    # a fan of triangles around a centre, laid out in UV as they are in 3D: edges and a corner shared
    corners = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 9)[:-1]])
    lines = ["v 0 0 0"] + [f"v {x} {y} 0" for x, y in corners]
    lines += ["vt 0.5 0.5"] + [f"vt {0.5 + 0.4 * x} {0.5 + 0.4 * y}" for x, y in corners]
    lines += [f"f 1/1 {i + 2}/{i + 2} {(i + 1) % 8 + 2}/{(i + 1) % 8 + 2}" for i in range(8)]
    mesh = load_mesh(write(tmp_path / "fan.obj", "\n".join(lines) + "\n"))
    assert mesh.notes == ()


def test_duck_overlapping_mirrored_halves_get_both_notes(shared_meshes):
    mesh = load_shared(shared_meshes, "Duck.glb")
    assert any("mirrored UVs" in note for note in mesh.notes)
    assert any("overlap" in note for note in mesh.notes)


# ---------------------------------------------------------------- the shared public meshes

# name: (welded vertex count, triangle count, Euler characteristic, border edges), from MANIFEST.md
SHARED_MESHES = {
    "bunny.off": (3485, 6966, 2, 0),
    "spot_triangulated.obj": (2930, 5856, 2, 0),
    "spot_quadrangulated.obj": (2930, 5856, 2, 0),
    "fuze.obj": (502, 1000, 2, 0),
    "torus.obj": (2304, 4608, 0, 0),
    "tube.obj": (60, 120, 0, 0),
    "camelhead.off": (11381, 22704, 1, 56),
    "cube_no_bottom.obj": (25, 40, 1, 8),
    "capsule.obj": (5002, 10200, 200, 0),
    "Duck.glb": (2108, 4212, 2, 0),
    "BoxTextured.glb": (8, 12, 2, 0),
}


@pytest.mark.parametrize("name", SHARED_MESHES)
def test_shared_mesh_welds_to_its_manifest_topology(shared_meshes, name):
    mesh = load_shared(shared_meshes, name)
    vertex_count, face_count, euler, border_edges = SHARED_MESHES[name]
    assert mesh.points.shape == (vertex_count, 3) and mesh.points.dtype == np.float64
    assert mesh.faces.shape == (face_count, 3) and mesh.faces.dtype == np.int32
    assert mesh.face_uvs.shape == (face_count, 3, 2) and mesh.face_uvs.dtype == np.float64
    assert mesh.face_part.shape == mesh.face_material.shape == (face_count,)
    assert mesh.face_part.max() < len(mesh.part_names) and mesh.face_material.max() < len(mesh.materials)
    assert euler_characteristic(mesh) == euler
    assert np.sum(edge_face_counts(mesh.faces) == 1) == border_edges
    # the texel map's UVs: the bake UVs, or UDIM tiles stacked into the unit square
    uvs = bake_texel_uvs(mesh)
    assert uvs.min() >= -UV_TOLERANCE and uvs.max() <= 1 + UV_TOLERANCE


@pytest.mark.parametrize("name", ["spot_triangulated.obj", "spot_quadrangulated.obj"])
def test_welded_spot_is_closed(shared_meshes, name):
    mesh = load_shared(shared_meshes, name)
    assert set(edge_face_counts(mesh.faces)) == {2}
    assert trimesh.Trimesh(mesh.points, mesh.faces, process=False).is_watertight


def test_spot_keeps_its_own_slightly_outside_uvs(shared_meshes):
    mesh = load_shared(shared_meshes, "spot_triangulated.obj")
    assert not mesh.uvs_generated
    # spot's UVs are otherwise clean: one mirrored island and one folded face, no overlaps
    (note,) = mesh.notes
    assert "mirrored UVs on 177 faces" in note and "1 whole island" in note
    assert mesh.face_uvs.min() == pytest.approx(-0.0522421)
    # spot's OBJ has no mtllib; trimesh's 2x2 grey placeholder must not pass for its texture.
    assert mesh.materials == (DEFAULT_MATERIAL,)


def test_fuze_texture_named_with_a_space_is_its_base_texture(shared_meshes):
    mesh = load_shared(shared_meshes, "fuze.obj")
    (material,) = mesh.materials
    assert material.base_texture.size == (1024, 1024) and material.base_texture.mode == "RGB"
    assert not mesh.uvs_generated


def test_capsule_keeps_its_200_degenerate_faces(shared_meshes):
    mesh = load_shared(shared_meshes, "capsule.obj")
    degenerate = face_areas(mesh.points, mesh.faces) == 0.0
    assert degenerate.sum() == 200
    # Each pole's 100 slivers share one zero-length edge and double up the 100 edges around it.
    counts = edge_face_counts(mesh.faces)
    assert np.sum(counts > 2) == 202
    assert set(edge_face_counts(mesh.faces[~degenerate])) == {2}
    assert mesh.materials[0].base_texture.size == (2048, 1024)


def test_duck_glb_has_its_base_color_texture(shared_meshes):
    mesh = load_shared(shared_meshes, "Duck.glb")
    (material,) = mesh.materials
    assert material.base_texture.size == (512, 512) and material.base_texture.mode in ("RGB", "RGBA")
    assert mesh.part_names == ("LOD3spShape",)
    assert not mesh.uvs_generated
    # The node scales the duck by 0.01.
    assert np.ptp(mesh.points, axis=0).max() < 3.0


def test_box_textured_lies_on_six_whole_udim_tiles(shared_meshes):
    # each side of the box fills one tile, 1001 to 1006, with one texture repeated on every side
    mesh = load_shared(shared_meshes, "BoxTextured.glb")
    assert not mesh.uvs_generated and mesh.udim.tiles == (1001, 1002, 1003, 1004, 1005, 1006)
    assert np.bincount(mesh.udim.face_block).tolist() == [2] * 6
    assert mesh.materials[0].base_texture.size == (256, 256)
    (note,) = mesh.notes
    assert "BoxTextured.glb" in note and "6 UDIM tiles" in note


def test_box_textured_without_udim_gets_an_atlas_and_is_kept_as_source(shared_meshes):
    mesh = load_mesh(shared_meshes / "BoxTextured.glb", udim=False)
    assert mesh.uvs_generated and mesh.udim is None
    assert mesh.source_face_uvs.max() == pytest.approx(6.0)
    assert mesh.face_uvs.min() >= 0.0 and mesh.face_uvs.max() <= 1.0
    (note,) = mesh.notes
    assert "BoxTextured.glb" in note and "outside [0, 1]" in note


@pytest.mark.parametrize("name", ["bunny.off", "torus.obj", "camelhead.off"])
def test_shared_mesh_without_uvs_gets_an_atlas(shared_meshes, name):
    mesh = load_shared(shared_meshes, name)
    assert mesh.uvs_generated and mesh.source_face_uvs is None
    assert mesh.face_uvs.min() >= 0.0 and mesh.face_uvs.max() <= 1.0
    assert f"{name} has no UVs" in mesh.notes[0]


def test_obj_and_mtl_in_latin_1_load_without_charset_normalizer(tmp_path, monkeypatch):
    # trimesh decodes text that is not UTF-8 with charset-normalizer, which a clean install lacks
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)
    (tmp_path / "paint.mtl").write_bytes("# peinture \xe0 l'eau\nnewmtl red\nKd 0.8 0.1 0.1\n".encode("latin-1"))
    obj = tmp_path / "latin.obj"
    obj.write_bytes(("# export\xe9 par un logiciel fran\xe7ais\nmtllib paint.mtl\nusemtl red\n" + TRIANGLE
                     + "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n").encode("latin-1"))
    mesh = load_mesh(obj)
    assert len(mesh.faces) == 1 and not mesh.uvs_generated
    assert [m.name for m in mesh.materials] == ["red"] and mesh.materials[0].base_color[:3] == (0.8, 0.1, 0.1)
