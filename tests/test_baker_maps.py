"""The maps the baker composes on the device, against the reference maths of flowtex/images.py.

Each test sets the per-texel accumulators a gather would leave (fluid fraction, per-fluid
fractions, trail, velocity) on a small plane whose UV island covers the lower-left quarter of a
16 x 16 image, composes one or two frames and compares every texel of the image, padding and
background included, with the value worked out by hand or with images.py's conversions.
"""

import math

import numpy as np
import pytest
import warp as wp

from flowtex.baker import Baker
from flowtex.images import linear_to_srgb8, srgb_to_linear, to_8bit
from flowtex.images import MapFile
from flowtex.particles import particles_at, seed_particles
from flowtex.primitives import plane
from flowtex.scene import Fluid, Scene
from flowtex.surface import Surface
from flowtex.texels import build_texel_map

SIZE = 16
RED, BLUE = (0.8, 0.1, 0.1), (0.1, 0.2, 0.9)
# fluid fractions that give alpha 0 (no fluid), 0 (at the edge: not covered), 0.5, 1 and 1
FRACTIONS = np.array([0.0, 0.15, 0.375, 0.6, 1.2], dtype=np.float32)


def coverage(fraction):
    """smoothstep(0.15, 0.6, fraction) in float32, as the baker defines coverage."""
    t = np.clip((np.float32(fraction) - np.float32(0.15)) / np.float32(0.45), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def make_baker(device, maps, fluids=(Fluid(name="red", color=RED),)) -> Baker:
    mesh = plane(size=1.0, divisions=1)
    surface = Surface.from_mesh(mesh, device=device)
    scene = Scene(particle_count=20, fluids=list(fluids), maps=maps)
    model, _ = seed_particles(surface, scene)
    texel_map = build_texel_map(mesh.face_uvs * 0.5, SIZE, padding=2, device=device)
    return Baker(surface, model, texel_map, scene, mesh)


def per_texel(baker: Baker, values_by_image_texel: np.ndarray) -> np.ndarray:
    """Values given per image texel (H * W, ...) in the baker's own texel order."""
    return values_by_image_texel[baker.cells.covered]


def compose(baker: Baker, **accumulators) -> dict[str, np.ndarray]:
    """One frame's images from accumulators given per image texel (H * W, ...)."""
    for name, values in accumulators.items():
        getattr(baker, name).assign(per_texel(baker, np.asarray(values, dtype=np.float32)))
    return baker.unpack(baker.compose().numpy())


def lay_stain(baker: Baker, fraction: np.ndarray, fluid_fraction: np.ndarray) -> None:
    """Lays the stain of one slice of a trail whose fluid fractions are given per image texel."""
    baker.take_trail_slice(per_texel(baker, fluid_fraction.astype(np.float32)))


def expected_image(baker: Baker, island_values: np.ndarray, background) -> np.ndarray:
    """Texel values (H * W, ...) padded as the texel map pads, ``background`` beyond."""
    image = island_values.reshape(SIZE, SIZE, *island_values.shape[1:])
    return baker.texel_map.pad(image, np.asarray(background, dtype=island_values.dtype))


def fraction_pattern() -> np.ndarray:
    """FRACTIONS repeated along each image row, shape (H * W,)."""
    return np.resize(FRACTIONS, SIZE * SIZE).astype(np.float32)


def srgb8(srgb_color) -> np.ndarray:
    """8-bit sRGB of an sRGB colour after its trip through linear light, as the baker stores it."""
    return linear_to_srgb8(srgb_to_linear(np.asarray(srgb_color, dtype=np.float32)))


def test_colour_map_is_the_dye_in_srgb_with_coverage_as_alpha(device):
    baker = make_baker(device, ("color",))
    fraction = fraction_pattern()
    image = compose(baker, texel_fraction=fraction)["color"]

    alpha = np.where(fraction > np.float32(0.15), to_8bit(coverage(fraction)), 0).astype(np.uint8)
    assert list(to_8bit(coverage(FRACTIONS))) == [0, 0, 128, 255, 255]
    rgba = np.concatenate([np.broadcast_to(srgb8(RED), (SIZE * SIZE, 3)), alpha[:, None]], axis=1)
    np.testing.assert_array_equal(image, expected_image(baker, rgba, [*srgb8(RED), 0]))


def test_colour_map_mixes_dyes_in_linear_light_and_keeps_the_last_one_under_zero_alpha(device):
    baker = make_baker(device, ("color",), fluids=(Fluid(name="red", color=RED), Fluid(name="blue", color=BLUE)))
    shares = np.tile([0.3, 0.9], (SIZE * SIZE, 1))
    first = compose(baker, texel_fraction=shares.sum(axis=1), texel_fluid_fraction=shares)["color"]
    # the fluid leaves: alpha drops, the dye it left stays
    second = compose(baker, texel_fraction=np.zeros(SIZE * SIZE), texel_fluid_fraction=0 * shares)["color"]

    mixed = linear_to_srgb8(np.float32(0.25) * srgb_to_linear(np.float32(RED))
                            + np.float32(0.75) * srgb_to_linear(np.float32(BLUE)))
    covered = np.broadcast_to(np.append(mixed, 255).astype(np.uint8), (SIZE * SIZE, 4))
    background = [*srgb8(RED), 0]
    np.testing.assert_array_equal(first, expected_image(baker, covered, background))
    left = covered.copy()
    left[:, 3] = 0
    np.testing.assert_array_equal(second, expected_image(baker, left, background))


def test_stain_blends_towards_the_passing_dye_and_keeps_its_strongest_alpha(device):
    baker = make_baker(device, ("stain",), fluids=(Fluid(name="red", color=RED), Fluid(name="blue", color=BLUE)))
    left_half = (np.arange(SIZE * SIZE) % SIZE < 4).astype(np.float32)
    lay_stain(baker, 1.2 * left_half, np.stack([1.2 * left_half, 0 * left_half], 1))
    # blue passes over everything at half coverage
    everywhere = np.full(SIZE * SIZE, 0.375, dtype=np.float32)
    lay_stain(baker, everywhere, np.stack([0 * everywhere, everywhere], 1))
    image = compose(baker)["stain"]

    red, blue, half = srgb_to_linear(np.float32(RED)), srgb_to_linear(np.float32(BLUE)), coverage(0.375)
    on_red = np.append(linear_to_srgb8(red * (1 - half) + blue * half), 255)
    # the first dye a texel gets is its colour, at the pass's alpha (not blue darkened by a blend with black)
    only_blue = np.append(linear_to_srgb8(blue), to_8bit(half))
    values = np.where(left_half[:, None] > 0, on_red, only_blue).astype(np.uint8)
    np.testing.assert_array_equal(image, expected_image(baker, values, [*srgb8(RED), 0]))


def test_wetness_fades_over_the_dry_time_once_the_fluid_has_gone(device):
    baker = make_baker(device, ("wetness",))
    fraction = fraction_pattern()
    first = compose(baker, texel_trail=fraction)["wetness"]
    second = compose(baker, texel_trail=np.zeros(SIZE * SIZE))["wetness"]

    wet = np.where(fraction > np.float32(0.15), coverage(fraction), 0).astype(np.float32)
    np.testing.assert_array_equal(first, expected_image(baker, to_8bit(wet), 0))
    faded = to_8bit(wet * np.float32(math.exp(-1.0 / (24.0 * 2.0))))
    assert faded.max() == 250
    np.testing.assert_array_equal(second, expected_image(baker, faded, 0))


def test_each_fluid_mask_is_its_own_coverage_where_the_fluid_covers_the_texel(device):
    baker = make_baker(device, ("mask",), fluids=(Fluid(name="red", color=RED), Fluid(name="blue", color=BLUE)))
    red = fraction_pattern()
    blue = np.full(SIZE * SIZE, 0.1, dtype=np.float32)
    images = compose(baker, texel_fraction=red + blue, texel_fluid_fraction=np.stack([red, blue], axis=1))

    covered = red + blue > np.float32(0.15)
    for name, share in (("red", red), ("blue", blue)):
        mask = np.where(covered, to_8bit(coverage(share)), 0).astype(np.uint8)
        np.testing.assert_array_equal(images[f"mask_{name}"], expected_image(baker, mask, 0))
    assert images["mask_blue"].max() == 0, "0.1 of the texel is below the coverage edge"


def test_flow_map_points_along_the_velocity_in_uv_with_speed_as_length(device):
    baker = make_baker(device, ("flow",))
    fraction = fraction_pattern()
    # the upright plane has u along +x: half the terminal speed along +x is R = 0.75, G = 0.5
    velocity = np.zeros((SIZE * SIZE, 3), dtype=np.float32)
    velocity[:, 0] = 0.5 * baker.speed_reference
    image = compose(baker, texel_fraction=fraction, texel_velocity=fraction[:, None] * velocity)["flow"]

    flowing = np.where((fraction > np.float32(0.15))[:, None], [191, 128, 0], [128, 128, 0]).astype(np.uint8)
    np.testing.assert_array_equal(image, expected_image(baker, flowing, [128, 128, 0]))


def test_composite_lays_the_dye_over_the_base_colour_in_linear_light(device):
    baker = make_baker(device, ("composite",))
    fraction = fraction_pattern()
    image = compose(baker, texel_fraction=fraction)["composite"]

    alpha = np.where(fraction > np.float32(0.15), coverage(fraction), 0).astype(np.float32)[:, None]
    white = np.float32(1.0)  # the plane's default material
    values = linear_to_srgb8(srgb_to_linear(np.float32(RED)) * alpha + white * (1 - alpha))
    assert list(values[fraction == 0][0]) == [255, 255, 255]
    np.testing.assert_array_equal(image, expected_image(baker, values, [0, 0, 0]))


def test_unasked_maps_are_neither_allocated_nor_computed(device, monkeypatch):
    baker = make_baker(device, ("wetness",), fluids=(Fluid(name="red"), Fluid(name="blue")))
    assert set(baker.image_slots) == {"wetness"} and baker.image_bytes == SIZE * SIZE
    assert baker.stain is None and baker.base_color is None and baker.face_uv_of_velocity is None
    assert baker.texel_velocity.shape == (1,) and baker.texel_dye8.shape == (1,)

    launched = []
    launch = wp.launch
    monkeypatch.setattr(wp, "launch", lambda kernel, *args, **kwargs: (launched.append(kernel.key),
                                                                       launch(kernel, *args, **kwargs)))
    images = compose(baker, texel_trail=fraction_pattern())
    assert set(images) == {"wetness"}
    assert launched == ["dry_wetness", "compose_wetness_image"]


def test_a_frame_is_one_host_buffer_whose_images_outlive_the_next_frame(device):
    maps = ("color", "stain", "wetness", "mask", "flow", "composite")
    baker = make_baker(device, maps, fluids=(Fluid(name="red", color=RED), Fluid(name="blue", color=BLUE)))
    shares = np.stack([fraction_pattern(), 0.5 * fraction_pattern()], axis=1)
    first = compose(baker, texel_fraction=shares.sum(axis=1), texel_fluid_fraction=shares)
    kept = {name: image.copy() for name, image in first.items()}
    compose(baker, texel_fraction=np.zeros(SIZE * SIZE), texel_fluid_fraction=0 * shares)

    assert set(first) == {"color", "stain", "wetness", "mask_red", "mask_blue", "flow", "composite"}
    assert baker.images_per_frame == len(first)
    assert all(np.shares_memory(first["color"].base, image) for image in first.values())
    for name, image in first.items():
        np.testing.assert_array_equal(image, kept[name], err_msg=name)


# ---------------------------------------------------------------- film maps: thickness, height, normal, roughness

FILM = 2.0e-3  # film_thickness of the test fluid [m]


def make_film_baker(device, maps, *, size=SIZE, uv_of=lambda uv: uv * 0.5, positions=None, **scene_options) -> Baker:
    """A baker on the unit plane (facing +z, u along +x, v along +y) whose UVs are ``uv_of`` of
    the plane's; its particles at ``positions`` (N, 2) [plane units] when given."""
    mesh = plane(size=1.0, divisions=1)
    mesh.face_uvs[:] = uv_of(mesh.face_uvs)
    surface = Surface.from_mesh(mesh, device=device)
    scene = Scene(particle_count=20, fluids=[Fluid(name="red", color=RED, film_thickness=FILM)], maps=maps,
                  **scene_options)
    if positions is None:
        model, state = seed_particles(surface, scene)
    else:
        face, bary = locate_on_plane(surface, positions / surface.stats.length_unit)
        spacing = float(np.min(np.linalg.norm(positions[1:] - positions[0], axis=1))) / surface.stats.length_unit
        model, state = particles_at(surface, scene, face, bary, np.zeros(len(positions), np.int32), spacing)
    texel_map = build_texel_map(mesh.face_uvs, size, padding=2, device=device)
    baker = Baker(surface, model, texel_map, scene, mesh)
    baker.state = state
    return baker


def locate_on_plane(surface: Surface, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face and barycentrics of points (N, 2) of the z = 0 plane [simulation units]."""
    corners = surface.host_points[surface.host_faces][:, :, :2]
    faces, barys = [], []
    for point in xy:
        for f, (a, b, c) in enumerate(corners):
            beta, gamma = np.linalg.solve(np.column_stack([b - a, c - a]), point - a)
            if min(beta, gamma, 1.0 - beta - gamma) >= -1e-12:
                faces.append(f)
                barys.append((1.0 - beta - gamma, beta, gamma))
                break
    return np.array(faces), np.array(barys)


def hexagonal_disc(radius: float, spacing: float) -> np.ndarray:
    """Points of a hexagonal lattice of ``spacing`` within ``radius`` of the origin, shape (N, 2)."""
    rows = np.arange(-radius, radius + spacing, spacing * math.sqrt(3) / 2)
    points = [(x + (k % 2) * spacing / 2, y) for k, y in enumerate(rows) for x in np.arange(-radius, radius + spacing, spacing)]
    points = np.array(points)
    return points[np.linalg.norm(points, axis=1) <= radius]


def test_thickness_of_a_disc_of_fluid_integrates_to_its_volume_and_is_the_film_depth_inside(device):
    disc = hexagonal_disc(0.2, 0.02)
    baker = make_film_baker(device, ("thickness",), size=128, uv_of=lambda uv: uv, positions=disc)
    thickness = baker.bake(baker.state)["thickness"]

    # each particle holds V_j = (m / rho0) d; the map integrates to their sum, sum_j V_j
    area_per_particle = baker.fluid_volume.numpy()[0]
    volume = len(disc) * area_per_particle * FILM
    integral = thickness.reshape(-1)[baker.cells.covered] @ baker.texel_area
    assert integral == pytest.approx(volume, rel=2e-3)
    # and at rest the film is d deep: the middle of the disc, a sixth of its radius around the centre
    u, v = np.meshgrid((np.arange(128) + 0.5) / 128 - 0.5, 0.5 - (np.arange(128) + 0.5) / 128)
    middle = np.hypot(u, v) < 0.2 / 6
    assert thickness[middle].mean() == pytest.approx(FILM, rel=0.01)
    assert thickness[np.hypot(u, v) > 0.2 + 2 * 0.04].max() == 0.0, "nothing beyond the disc and its kernel"


def test_height_is_the_thickness_over_its_scale_twice_the_film(device):
    baker = make_film_baker(device, ("thickness", "height"))
    fraction = fraction_pattern()
    images = compose(baker, texel_fraction=fraction)

    assert baker.height_scale == 2 * FILM
    expected = expected_image(baker, np.float32(FILM) * fraction, 0)
    np.testing.assert_allclose(images["thickness"], expected, rtol=1e-6)
    np.testing.assert_allclose(images["height"], expected / np.float32(2 * FILM), rtol=1e-6)
    assert baker.file_of("height").metadata == (("flowtex:height_scale_m", "0.004"),)


def decoded_normals(image: np.ndarray) -> np.ndarray:
    """Unit tangent-space normals from a normal map's [0, 1] RGB."""
    return 2.0 * image.astype(np.float64) - 1.0


def test_a_flat_film_or_none_gives_the_flat_normal(device):
    baker = make_film_baker(device, ("normal",))
    image = compose(baker, texel_slope=np.zeros((SIZE * SIZE, 3)))["normal"]
    np.testing.assert_allclose(image, np.broadcast_to([0.5, 0.5, 1.0], image.shape), atol=1e-6)


def test_a_height_ramp_tilts_the_normal_by_its_slope_in_the_texels_tangent_frame(device):
    # slope 0.1 along +x (the plane's +u) and 0.2 along +y (+v): n = normalize(-0.1, -0.2, 1)
    slope = np.tile([0.1, 0.2, 0.0], (SIZE * SIZE, 1))
    expected = np.array([-0.1, -0.2, 1.0]) / math.sqrt(1.05)
    cases = {
        "opengl": (lambda uv: uv * 0.5, expected),
        "directx": (lambda uv: uv * 0.5, expected * [1, -1, 1]),  # green points down the image
        # a mirrored island: +u runs along -x, so the slope's R flips while V stays up
        "mirrored": (lambda uv: np.stack([0.5 - 0.5 * uv[..., 0], 0.5 * uv[..., 1]], axis=-1), expected * [-1, 1, 1]),
        # UVs turned a quarter: +u runs along +y, +v along -x
        "turned": (lambda uv: np.stack([0.5 * uv[..., 1], 0.5 - 0.5 * uv[..., 0]], axis=-1), np.array([-0.2, 0.1, 1.0]) / math.sqrt(1.05)),
    }
    for case, (uv_of, normal) in cases.items():
        baker = make_film_baker(device, ("normal",), uv_of=uv_of,
                                normal_convention="directx" if case == "directx" else "opengl")
        image = compose(baker, texel_slope=slope)["normal"]
        covered = baker.texel_map.pad_source >= 0
        np.testing.assert_allclose(decoded_normals(image).reshape(-1, 3)[covered], np.broadcast_to(normal, (covered.sum(), 3)),
                                   atol=2e-6, err_msg=case)


def test_the_normal_map_has_the_slope_of_the_thickness_map(device):
    # three particles' bumps: the normal's slope -n_xy / n_z against central differences of the thickness
    points = np.array([[0.0, 0.0], [0.05, 0.02], [-0.03, 0.04]])
    baker = make_film_baker(device, ("thickness", "normal"), size=256, uv_of=lambda uv: uv, positions=points)
    images = baker.bake(baker.state)
    thickness, normal = images["thickness"].astype(np.float64), decoded_normals(images["normal"])

    texel_m = 1.0 * baker.particles.meters_per_simulation_unit / baker.surface.stats.length_unit / 256
    d_dx = (thickness[1:-1, 2:] - thickness[1:-1, :-2]) / (2 * texel_m)
    d_dy = -(thickness[2:, 1:-1] - thickness[:-2, 1:-1]) / (2 * texel_m)  # row 0 is the top (+v, +y)
    slope_x = -normal[1:-1, 1:-1, 0] / normal[1:-1, 1:-1, 2]
    slope_y = -normal[1:-1, 1:-1, 1] / normal[1:-1, 1:-1, 2]
    steepest = np.abs(d_dx).max()
    assert steepest > 0.03, "the bumps are steep enough to test"
    np.testing.assert_allclose(slope_x, d_dx, atol=0.01 * steepest)
    np.testing.assert_allclose(slope_y, d_dy, atol=0.01 * steepest)


def test_roughness_goes_from_the_base_when_dry_to_a_wet_films_when_wet(device):
    baker = make_film_baker(device, ("roughness",), base_roughness=0.7)
    fraction = fraction_pattern()
    image = compose(baker, texel_trail=fraction)["roughness"]

    wet = np.where(fraction > np.float32(0.15), coverage(fraction), 0).astype(np.float32)
    expected = expected_image(baker, np.float32(0.7) * (1 - wet) + np.float32(0.05) * wet, 0.7)
    np.testing.assert_allclose(image, expected, rtol=1e-6)
    assert image[fraction.reshape(SIZE, SIZE) == 0].max() == pytest.approx(0.7)  # wetness 0: the base
    assert image.min() == pytest.approx(0.05)  # wetness 1: a wet film's
    assert baker.wetness is not None and baker.stain is None


def test_film_maps_build_only_what_they_need(device, monkeypatch):
    launched = []
    launch = wp.launch
    monkeypatch.setattr(wp, "launch", lambda kernel, *args, **kwargs: (launched.append(kernel.key),
                                                                       launch(kernel, *args, **kwargs)))
    baker = make_film_baker(device, ("thickness", "height"))
    # the thickness comes from the fluid fractions: no slope, no tangent frames, no trail
    assert baker.texel_slope.shape == (1,) and baker.corner_tangent is None and baker.texel_bary is None
    assert baker.wetness is None and not baker.with_trail
    launched.clear()
    compose(baker, texel_fraction=fraction_pattern())
    assert launched == ["compose_thickness_image", "compose_thickness_image"]

    baker = make_film_baker(device, ("normal",))
    assert baker.texel_slope.shape == (baker.texel_count,) and baker.corner_tangent is not None
    assert baker.texel_velocity.shape == (1,) and baker.face_uv_of_velocity is None


def test_film_maps_are_float_images_written_as_16_bit_png(device):
    baker = make_film_baker(device, ("thickness", "height", "normal", "roughness", "wetness"))
    assert {name: slot.dtype for name, slot in baker.image_slots.items()} == {
        "thickness": np.float32, "height": np.float32, "normal": np.float32, "roughness": np.float32,
        "wetness": np.uint8}
    files = {name: baker.file_of(name) for name in baker.maps}
    assert files["height"] == MapFile("png", "unit", 16, "float", (("flowtex:height_scale_m", "0.004"),))
    assert (files["normal"].png_bits, files["roughness"].png_bits, files["thickness"].encoding) == (16, 8, "metres")
    assert files["normal"].name("normal", 7) == "normal.0007.png"


def test_a_frame_buffer_larger_than_a_row_holds_the_same_images(device, monkeypatch):
    # at 8192 x 8192 a frame of float maps is over 2 GiB, more than one Warp dimension holds
    maps = ("color", "normal", "height")
    baker = make_film_baker(device, maps)
    whole = compose(baker, texel_fraction=fraction_pattern(), texel_slope=np.tile([0.1, 0.0, 0.0], (SIZE * SIZE, 1)))
    whole = {name: image.copy() for name, image in whole.items()}
    monkeypatch.setattr("flowtex.baker.FRAME_BUFFER_ROW_BYTES", 48)
    buffer = baker.frame_buffer(device)
    assert buffer.shape == (-(-baker.image_bytes // 48), 48)
    rows = baker.unpack(baker.compose(buffer).numpy())
    for name in maps:
        np.testing.assert_array_equal(rows[name], whole[name], err_msg=name)
