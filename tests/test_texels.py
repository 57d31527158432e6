import numpy as np
import pytest
import trimesh

from flowtex.texels import build_texel_map

UNIT_SQUARE = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)
LOWER_LEFT_HALF = np.array([[[0, 0], [1, 0], [0, 1]]], dtype=np.float64)


def texel_centers(width, height):
    """UV of every texel centre, shape (height * width, 2), row 0 at the top (v = 1)."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([(x + 0.5) / width, 1 - (y + 0.5) / height], axis=-1).reshape(-1, 2)


def interpolate_uv(texel_map, face_uvs):
    """UV of each covered texel, interpolated from its face's corners with its barycentrics."""
    face = texel_map.texel_face.numpy()
    bary = texel_map.texel_bary.numpy()
    covered = texel_map.covered.numpy()
    return np.einsum("ki,kij->kj", bary[covered], face_uvs[face[covered]])


def cross_2d(p, q):
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


def grid_square(u0, v0, u1, v1):
    """Two faces covering the UV rectangle [u0, u1] x [v0, v1]."""
    return np.array([[[u0, v0], [u1, v0], [u1, v1]], [[u0, v0], [u1, v1], [u0, v1]]], dtype=np.float64)


def test_unit_square_covers_every_texel_once_and_barycentrics_reproduce_uv(device):
    width, height = 16, 24
    texel_map = build_texel_map(UNIT_SQUARE, width, height, device=device)

    face = texel_map.texel_face.numpy()
    assert face.shape == (width * height,) and face.dtype == np.int32
    assert set(np.unique(face)) == {0, 1}
    np.testing.assert_array_equal(texel_map.covered.numpy(), np.arange(width * height))
    np.testing.assert_allclose(interpolate_uv(texel_map, UNIT_SQUARE), texel_centers(width, height), atol=1e-5)


def test_texel_centre_on_a_shared_edge_goes_to_the_lower_face(device):
    width = 16
    texel_map = build_texel_map(UNIT_SQUARE, width, device=device)

    # The diagonal u = v passes through the centres of texels with x + y = width - 1.
    face = texel_map.texel_face.numpy().reshape(width, width)
    y, x = np.mgrid[0:width, 0:width]
    np.testing.assert_array_equal(face[x + y == width - 1], 0)


def test_lower_left_triangle_covers_its_texels_and_a_conservative_border(device):
    width, height = 32, 24
    texel_map = build_texel_map(LOWER_LEFT_HALF, width, height, device=device)

    center = texel_centers(width, height)
    # How far each centre lies beyond the diagonal u + v = 1, against how far a texel's square reaches.
    beyond = center.sum(axis=1) - 1
    square_reach = 0.5 / width + 0.5 / height
    face = texel_map.texel_face.numpy()
    assert np.all(face[beyond <= 0.99 * square_reach] == 0)
    assert np.all(face[beyond >= square_reach] == -1)
    assert np.any((beyond > 1e-9) & (face == 0)), "expected conservatively covered texels past the diagonal"

    # Centres past the diagonal sample its nearest point; those inside sample themselves.
    covered = texel_map.covered.numpy()
    expected = center[covered] - np.maximum(beyond[covered], 0)[:, None] / 2
    np.testing.assert_allclose(interpolate_uv(texel_map, LOWER_LEFT_HALF), expected, atol=1e-5)


def test_overlapping_faces_pick_the_lower_face_index(device):
    width = 32
    small = [[0.25, 0.25], [0.75, 0.25], [0.25, 0.75]]
    large = [[-1, -1], [3, -1], [-1, 3]]

    small_first = build_texel_map(np.array([small, large]), width, device=device).texel_face.numpy()
    large_first = build_texel_map(np.array([large, small]), width, device=device).texel_face.numpy()

    inside_small = build_texel_map(np.array([small]), width, device=device).texel_face.numpy() == 0
    assert inside_small.any()
    np.testing.assert_array_equal(small_first, np.where(inside_small, 0, 1))
    np.testing.assert_array_equal(large_first, 0)


def test_exact_coverage_wins_over_a_lower_face_conservative_coverage(device):
    width, height = 32, 24
    upper_right_half = [[1, 0], [1, 1], [0, 1]]
    face_uvs = np.array([LOWER_LEFT_HALF[0], upper_right_half])
    texel_map = build_texel_map(face_uvs, width, height, device=device)

    beyond = texel_centers(width, height).sum(axis=1) - 1
    face = texel_map.texel_face.numpy()
    np.testing.assert_array_equal(face[beyond < -1e-9], 0)
    np.testing.assert_array_equal(face[beyond > 1e-9], 1)


def test_face_partly_outside_the_image_is_clipped_not_wrapped(device):
    width = 16
    partly_outside = [[0.5, 0.5], [1.5, 0.5], [0.5, 1.5]]
    far_outside = [[1.2, 0.2], [1.8, 0.2], [1.2, 0.8]]
    huge = [[1e20, 0], [2e20, 0], [1e20, 1e20]]
    texel_map = build_texel_map(np.array([partly_outside, far_outside, huge]), width, device=device)

    # The clipped face fills the top-right quadrant, whose edges lie on texel boundaries.
    expected = np.full((width, width), -1)
    expected[: width // 2, width // 2 :] = 0
    np.testing.assert_array_equal(texel_map.texel_face.numpy().reshape(width, width), expected)


def test_degenerate_face_covers_nothing(device):
    width = 16
    collinear = [[0.1, 0.1], [0.5, 0.5], [0.9, 0.9]]
    repeated = [[0.3, 0.7], [0.3, 0.7], [0.6, 0.2]]
    not_a_number = [[np.nan, 0.1], [0.5, 0.5], [0.9, 0.1]]
    texel_map = build_texel_map(np.array([collinear, repeated, not_a_number]), width, device=device)

    np.testing.assert_array_equal(texel_map.texel_face.numpy(), -1)
    np.testing.assert_array_equal(texel_map.texel_bary.numpy(), 0)
    assert texel_map.covered.shape == (0,)
    np.testing.assert_array_equal(texel_map.pad_source, -1)


def test_padding_takes_each_texel_from_the_nearest_covered_texel_within_reach(device):
    width, padding = 32, 3
    # Covers texels x in [8, 16), y in [8, 16) exactly.
    texel_map = build_texel_map(grid_square(0.25, 0.5, 0.5, 0.75), width, padding=padding, device=device)

    source = texel_map.pad_source
    assert source.dtype == np.int64 and source.shape == (width * width,)
    covered = texel_map.covered.numpy()
    np.testing.assert_array_equal(source[covered], covered)

    cells = np.stack(np.divmod(np.arange(width * width), width), axis=-1)
    distance_to = np.linalg.norm(cells[:, None, :] - cells[None, covered, :], axis=-1)
    nearest = distance_to.min(axis=1)
    within = nearest <= padding
    np.testing.assert_array_equal(source[~within], -1)
    np.testing.assert_allclose(np.linalg.norm(cells[within] - cells[source[within]], axis=-1), nearest[within])
    assert np.all(np.isin(source[within], covered))


def test_default_padding_scales_with_width(device):
    width, height = 512, 16
    # One column of texels, x = 256; the default padding is 512 // 128 = 4 texels.
    texel_map = build_texel_map(grid_square(0.5, 0, 0.5 + 1 / width, 1), width, height, device=device)

    row = texel_map.pad_source.reshape(height, width)[0]
    assert np.all(row[256 - 4 : 256 + 5] == 256)
    assert row[256 - 5] == -1 and row[256 + 5] == -1


def test_pad_spreads_island_colours_and_fills_the_background(device):
    width, height = 24, 16
    texel_map = build_texel_map(grid_square(0.25, 0.25, 0.5, 0.75), width, height, padding=2, device=device)
    rng = np.random.default_rng(7)
    image = rng.random((height, width, 3)).astype(np.float32)
    original = image.copy()

    background = np.array([0.1, 0.2, 0.3], dtype=np.float32)
    padded = texel_map.pad(image, background)

    source = texel_map.pad_source
    expected = np.where((source >= 0)[:, None], image.reshape(-1, 3)[source], background).reshape(image.shape)
    assert padded.dtype == image.dtype
    np.testing.assert_array_equal(padded, expected)
    np.testing.assert_array_equal(image, original)

    grey = texel_map.pad(image[..., 0])
    expected_grey = np.where(source >= 0, image[..., 0].reshape(-1)[source], 0).reshape(height, width)
    np.testing.assert_array_equal(grey, expected_grey)


def test_overlapping_random_faces_give_the_same_map_every_build(device):
    width = 48
    rng = np.random.default_rng(3)
    face_uvs = rng.uniform(-0.2, 1.2, size=(300, 3, 2))

    first = build_texel_map(face_uvs, width, device=device)
    second = build_texel_map(face_uvs, width, device=device)
    np.testing.assert_array_equal(first.texel_face.numpy(), second.texel_face.numpy())
    np.testing.assert_array_equal(first.texel_bary.numpy(), second.texel_bary.numpy())
    np.testing.assert_array_equal(first.covered.numpy(), second.covered.numpy())
    np.testing.assert_array_equal(first.pad_source, second.pad_source)

    # A texel whose centre lies clearly inside or outside each face belongs to the lowest-index face
    # containing it: exact coverage outranks conservative. Signed distances are in texels.
    a, b, c = (face_uvs[None, :, k] for k in range(3))
    p = texel_centers(width, width)[:, None]
    det = cross_2d(b - a, c - a)
    areas = [cross_2d(c - b, p - b), cross_2d(a - c, p - c), cross_2d(b - a, p - a)]
    bary = np.stack(areas, axis=-1) / det[..., None]
    edges = np.stack([c - b, a - c, b - a], axis=-2)
    bary_per_texel = np.abs(edges[..., ::-1]).sum(axis=-1) / width / np.abs(det)[..., None]
    distance_inside = (bary / bary_per_texel).min(axis=-1)
    inside = distance_inside > 0.01
    unambiguous = np.all(np.abs(distance_inside) > 0.01, axis=1) & inside.any(axis=1)
    assert unambiguous.mean() > 0.5
    np.testing.assert_array_equal(first.texel_face.numpy()[unambiguous], inside.argmax(axis=1)[unambiguous])


def test_spot_uvs_give_a_plausible_position_map(shared_meshes, device):
    mesh = trimesh.load(shared_meshes / "spot_triangulated.obj", process=False)
    face_uvs = mesh.visual.uv[mesh.faces]
    texel_map = build_texel_map(face_uvs, 256, device=device)

    covered = texel_map.covered.numpy()
    assert 0.3 < covered.size / 256**2 < 0.95
    bary = texel_map.texel_bary.numpy()[covered]
    np.testing.assert_allclose(bary.sum(axis=1), 1, atol=1e-5)
    assert bary.min() >= -1e-6
    assert np.all(texel_map.texel_face.numpy()[covered] < len(face_uvs))


def test_malformed_face_uvs_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        build_texel_map(np.zeros((4, 3)), 16, device="cpu")
