"""Adhesion along the surface and the wettability map (issue 17, deliverable 2): drops pinned below
the critical tilt asin(w a_adh / g) and braked by w a_adh above it, the retention's explicit
step, the map's sampling, a rivulet held or diverted by a stripe of low wettability, and scenes
that use neither building no pass.

The plane is upright (facing +z, u along x, v along y); a tilt of the plate from horizontal is
gravity g (0, -sin(tilt), -cos(tilt)), downhill is -y. The plane is 1 mesh unit across, and
since its diagonal is taken as 1 m, 1 unit is 1/sqrt(2) m.
"""

import math

import numpy as np
import pytest
import warp as wp
from PIL import Image

from flowtex.adhesion import wettability_at, wettability_difference
from flowtex.errors import FlowtexError
from flowtex.particles import particles_at, seed_particles
from flowtex.primitives import plane
from flowtex.scene import Fluid, Scene, Source
from flowtex.scene_file import load_scene
from flowtex.simulation import Simulation
from flowtex.surface import Surface, SurfaceArrays
from flowtex.uv_maps import UvMap
from test_drips import ON_THE_SMALL_PLATE, two_plates

G = 9.81


def tilted(tilt_degrees: float) -> tuple[float, float, float]:
    t = math.radians(tilt_degrees)
    return 0.0, -G * math.sin(t), -G * math.cos(t)


def simulate(scene: Scene, frames: int, divisions: int = 8) -> tuple[Simulation, list[np.ndarray]]:
    """The scene on the upright plane; the particles' positions after each frame."""
    surface = Surface.from_mesh(plane(size=1.0, divisions=divisions), device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    positions = [state.particle_x.numpy().copy()]
    for frame in range(1, frames + 1):
        simulation.advance_frame(frame)
        positions.append(simulation.state.particle_x.numpy().copy())
    return simulation, positions


DROP = Source(kind="uv_rect", rect=(0.45, 0.55, 0.55, 0.65))
DRAG = 15.0


@pytest.mark.parametrize("adhesion, tilt", [(3.0, 14.8), (3.0, 20.8), (6.0, 20.8), (6.0, 34.7), (6.0, 40.7)])
def test_a_drop_stays_below_the_critical_tilt_and_runs_above_it_at_g_sin_tilt_minus_adhesion(adhesion, tilt):
    """The critical tilt is asin(a / g): 17.8 degrees for a = 3 m/s^2, 37.7 for 6. Three degrees
    below it the drop settles (its seeded patch relaxes) and then stands still, every particle
    at rest to round-off; three above it runs, and once its drag balances the net pull it slides at the
    terminal speed (g sin(tilt) - a) / drag. 20.8 degrees runs at a = 3 and stands at a = 6:
    the critical tilt moves with the adhesion."""
    scene = Scene(fluids=[Fluid(name="drop", adhesion=adhesion, drag=DRAG, source=DROP)], particle_count=60,
                  gravity=tilted(tilt))
    simulation, positions = simulate(scene, frames=14)
    mpu = simulation.particles.meters_per_simulation_unit
    runs = G * math.sin(math.radians(tilt)) > adhesion
    v = simulation.state.particle_v.numpy()
    if runs:
        terminal = (G * math.sin(math.radians(tilt)) - adhesion) / DRAG / mpu
        assert -v[:, 1].mean() == pytest.approx(terminal, rel=0.02)
        assert positions[-1][:, 1].mean() < positions[7][:, 1].mean() - 5.0 * terminal / 24.0
    else:
        # the retention cancels the drive to round-off: speeds of 1e-13 units/s, not 1e-2
        assert np.abs(v).max() < 1e-9
        np.testing.assert_allclose(positions[-1], positions[8], atol=1e-7)  # nothing has moved for six frames
        # the patch's relaxation spread it, its centroid going downhill by less than h / 4
        crept = positions[0][:, 1].mean() - positions[-1][:, 1].mean()
        assert 0.0 <= crept < 0.25 * simulation.particles.smoothing_length


def test_a_sliding_particle_stops_after_v_squared_over_2a_and_never_turns_back():
    """On a level plate with no drag a particle started at v0 is braked by the kinetic retention
    alone, at a: it stops after v0^2 / (2 a) (to within the explicit step's v0 dt / 2), its
    velocity pointing forward every frame until it is zero (to round-off)."""
    surface = Surface.from_mesh(plane(size=1.0, divisions=4), device="cpu")
    scene = Scene(fluids=[Fluid(name="drop", adhesion=4.0, drag=0.0)], particle_count=1, gravity=(0.0, 0.0, -G))
    particles, state = particles_at(surface, scene, np.array([0]), np.array([[0.6, 0.3, 0.1]]),
                                    np.zeros(1, np.int32), 0.05)
    start = state.particle_x.numpy()[0].copy()
    v0 = 0.5
    state.particle_v.assign(np.array([[v0, 0.0, 0.0]], dtype=np.float32))
    simulation = Simulation(surface, particles, state, scene)
    a = 4.0 / particles.meters_per_simulation_unit
    for frame in range(1, 7):
        simulation.advance_frame(frame)
        assert simulation.state.particle_v.numpy()[0, 0] >= 0.0
    assert np.abs(simulation.state.particle_v.numpy()).max() < 1e-9
    travelled = simulation.state.particle_x.numpy()[0] - start
    assert travelled[0] == pytest.approx(v0**2 / (2.0 * a), rel=0.02)
    assert abs(travelled[1]) < 1e-6


@wp.kernel
def eval_wettability(surface: SurfaceArrays, wettability: UvMap, face: wp.array(dtype=wp.int32),
                     bary: wp.array(dtype=wp.vec3), h: float, w: wp.array(dtype=float),
                     difference: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    w[i] = wettability_at(wettability, face[i], bary[i])
    difference[i] = wettability_difference(surface, wettability, face[i], bary[i], h)


def test_the_map_is_read_bilinearly_and_its_difference_across_h_is_h_times_its_gradient(tmp_path):
    """A ramp w = (256 u - 0.5) / 255 (texel column c holds c / 255, exact in 8 bits): bilinear
    interpolation reproduces it between texel centres, and the difference across h is
    h dw/dx = h 256 / 255 along x (u runs along x over 1 unit) and nothing along y."""
    ramp = np.tile(np.arange(256, dtype=np.uint8), (16, 1))
    Image.fromarray(ramp).save(tmp_path / "ramp.png")
    surface = Surface.from_mesh(plane(size=1.0, divisions=4), device="cpu")
    scene = Scene(fluids=[Fluid(name="drop", adhesion=4.0)], wettability=tmp_path / "ramp.png")
    from flowtex.adhesion import wettability_map

    wettability, lowest = wettability_map(surface, scene)
    assert lowest == 0.0
    rng = np.random.default_rng(1)
    face = rng.integers(0, surface.stats.face_count, 64)
    bary = rng.dirichlet([1.0, 1.0, 1.0], 64)
    u = np.einsum("nk,nk->n", bary, surface.host_face_uvs[face, :, 0])
    inside = (u > 0.05) & (u < 0.95)
    h = 0.04
    w = wp.zeros(64, dtype=float, device="cpu")
    difference = wp.zeros(64, dtype=wp.vec3, device="cpu")
    wp.launch(eval_wettability, dim=64, inputs=[surface.arrays, wettability,
                                               wp.array(face.astype(np.int32), dtype=wp.int32, device="cpu"),
                                               wp.array(bary, dtype=wp.vec3, device="cpu"), h],
              outputs=[w, difference], device="cpu")
    np.testing.assert_allclose(w.numpy()[inside], (256.0 * u[inside] - 0.5) / 255.0, atol=1e-5)
    np.testing.assert_allclose(difference.numpy()[inside], np.tile([h * 256.0 / 255.0, 0.0, 0.0], (inside.sum(), 1)),
                               atol=1e-5)


def stripe(path, angle_degrees: float = 0.0, low: float = 0.0, size: int = 256) -> None:
    """A white map with a stripe of wettability ``low`` between v = 0.4 and 0.5 at the centre,
    turned by ``angle_degrees`` from horizontal (falling to the left)."""
    centre = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(centre, 1.0 - centre)
    across = v - math.tan(math.radians(angle_degrees)) * (u - 0.5)
    image = np.where((across > 0.4) & (across < 0.5), low, 1.0)
    Image.fromarray(np.round(image * 255.0).astype(np.uint8)).save(path)


RIVULET = Source(kind="uv_rect", rect=(0.47, 0.52, 0.53, 0.67))


def rivulet(wettability, tilt: float, frames: int = 48) -> np.ndarray:
    """UVs of a rivulet of adhesion 6 m/s^2 (drag 8/s) started above the stripe, after ``frames``."""
    scene = Scene(fluids=[Fluid(name="rivulet", adhesion=6.0, drag=8.0, source=RIVULET)], particle_count=120,
                  gravity=tilted(tilt), wettability=wettability)
    _, positions = simulate(scene, frames, divisions=16)
    return positions[-1][:, :2] + 0.5


def test_a_rivulet_is_held_above_a_stripe_of_low_wettability(tmp_path):
    """At g sin(tilt) = 1.1 a the rivulet runs on the wettable plate (a control without a map
    crosses the stripe's band); at the stripe's upper edge the retention a plus the contrast's
    pull a (1 - 0) hold it: after 2 s most of it is still above the stripe."""
    stripe(tmp_path / "stripe.png")
    tilt = math.degrees(math.asin(1.1 * 6.0 / G))
    held = rivulet(tmp_path / "stripe.png", tilt)
    free = rivulet(None, tilt)
    assert np.mean(held[:, 1] > 0.5) >= 0.75
    assert np.mean(free[:, 1] > 0.5) <= 0.1


def test_a_rivulet_meeting_an_oblique_stripe_is_diverted_along_it(tmp_path):
    """A stripe at 60 degrees from horizontal, g sin(tilt) = 1.4 a: across the stripe's edge
    gravity pulls 0.7 a, less than the edge holds (2 a), along it 1.21 a, more than the retention,
    so the rivulet turns and runs down along the edge, to the left, where the control runs
    straight down."""
    stripe(tmp_path / "oblique.png", angle_degrees=60.0)
    tilt = math.degrees(math.asin(1.4 * 6.0 / G))
    diverted = rivulet(tmp_path / "oblique.png", tilt)
    free = rivulet(None, tilt)
    assert diverted[:, 0].mean() < 0.5 - 0.08
    assert abs(free[:, 0].mean() - 0.5) < 0.01


def test_a_scene_without_adhesion_or_wettability_builds_no_adhesion_pass(tmp_path):
    stripe(tmp_path / "stripe.png")
    plain = Scene(fluids=[Fluid(name="paint", source=DROP)], particle_count=30, gravity=tilted(30.0))
    simulation, _ = simulate(plain, frames=1)
    assert "adhesion" not in simulation.passes and simulation.solver.surface_forces == []
    zero = Scene(fluids=[Fluid(name="paint", adhesion=0.0, source=DROP)], particle_count=30, gravity=tilted(30.0))
    simulation, _ = simulate(zero, frames=1)
    assert "adhesion" not in simulation.passes
    held = Scene(fluids=[Fluid(name="paint", adhesion=3.0, source=DROP), Fluid(name="water", source=DROP)],
                 particle_count=30, gravity=tilted(30.0), wettability=tmp_path / "stripe.png")
    simulation, _ = simulate(held, frames=1)
    assert simulation.passes.index("adhesion") == simulation.passes.index("integrate") - 1


def test_a_wettability_map_with_no_adhesion_to_scale_is_refused(tmp_path):
    stripe(tmp_path / "stripe.png")
    scene = Scene(fluids=[Fluid(name="paint", adhesion=0.0)], wettability=tmp_path / "stripe.png")
    with pytest.raises(FlowtexError, match=r"^scene: wettability = .* steers nothing: no fluid has an adhesion above 0"):
        scene.validate()


def test_a_scene_file_names_its_wettability_map_relative_to_itself(tmp_path):
    stripe(tmp_path / "wet.png")
    (tmp_path / "scene.toml").write_text('wettability = "wet.png"\n[[fluids]]\nname = "paint"\nadhesion = 5.0\n')
    assert load_scene(tmp_path / "scene.toml").wettability == tmp_path / "wet.png"


def test_a_film_under_a_plate_drips_where_the_map_lowers_its_adhesion_below_gravity(tmp_path):
    """Adhesion 12 m/s^2 holds a film under a ceiling (g = 9.81) where the substrate is fully
    wettable; on a substrate of wettability 0.5 it holds 6 and the film drips."""
    mesh, upper_faces = two_plates(upper_faces_down=True)
    surface = Surface.from_mesh(mesh, device="cpu")
    for grey, drips in [(255, False), (128, True)]:
        Image.fromarray(np.full((8, 8), grey, dtype=np.uint8)).save(tmp_path / "wet.png")
        scene = Scene(fluids=[Fluid(name="paint", adhesion=12.0, source=ON_THE_SMALL_PLATE)], particle_count=120,
                      wettability=tmp_path / "wet.png")
        particles, state = seed_particles(surface, scene)
        simulation = Simulation(surface, particles, state, scene)
        simulation.advance_frame(1)
        assert (simulation.drips is not None) == drips
        if drips:
            assert np.all(simulation.state.particle_airborne.numpy() != 0)
