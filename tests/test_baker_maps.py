"""The maps the baker composes on the device, against the reference maths of flowtex/images.py.

Each test sets the per-texel accumulators a gather would leave (fluid fraction, per-fluid
fractions, trail, velocity) on a small plane whose UV island covers the lower-left quarter of a
16 x 16 image, composes one or two frames and compares every texel of the image, padding and
background included, with the value worked out by hand or with images.py's conversions.
"""

import math

import numpy as np
import warp as wp

from flowtex.baker import Baker
from flowtex.images import linear_to_srgb8, srgb_to_linear, to_8bit
from flowtex.particles import seed_particles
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
    compose(baker, texel_trail=1.2 * left_half, texel_trail_fluid=np.stack([1.2 * left_half, 0 * left_half], 1))
    # blue passes over everything at half coverage
    everywhere = np.full(SIZE * SIZE, 0.375, dtype=np.float32)
    image = compose(baker, texel_trail=everywhere, texel_trail_fluid=np.stack([0 * everywhere, everywhere], 1))["stain"]

    red, blue, half = srgb_to_linear(np.float32(RED)), srgb_to_linear(np.float32(BLUE)), coverage(0.375)
    on_red = np.append(linear_to_srgb8(red * (1 - half) + blue * half), 255)
    only_blue = np.append(linear_to_srgb8(blue * half), to_8bit(half))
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
