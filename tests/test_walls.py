"""Walls: boundary samples fill the kernel behind open borders and obstacle outlines, so a particle
at a wall has the interior's density, compressed fluid released against a wall stays off it,
the wall pushes back against motion into it, a no-slip channel follows Poiseuille's profile, a
collapsing column never runs faster than its released potential energy allows, and a
frictionless one never gains energy."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from flowtex.errors import FlowtexError
from flowtex.indicators import ENERGY_RATIO_LIMIT
from flowtex.particles import particles_at
from flowtex.primitives import plane, rectangle, uv_sphere
from flowtex.scene import Fluid, Obstacle, Scene
from flowtex.scene_file import load_scene
from flowtex.simulation import Simulation
from flowtex.solvers.neighbor import SolverNeighbor
from flowtex.sph import poly6_constant
from flowtex.surface import Surface
from flowtex.validation import _locate_on_rectangle, _with_sound_speed, poiseuille_velocity
from flowtex.walls import border_wall_samples, total_energy, triangle_centroids

ROW = np.sqrt(3.0) / 2.0  # row spacing of a hexagonal lattice, in spacings


def hexagonal_lattice(lower, upper, spacing: float) -> np.ndarray:
    """Points of a hexagonal lattice filling the box [lower, upper] (2D): rows (their pitch
    stretched by a few percent to fit a whole number of them) each with a band of its own, so
    the box is the fluid's area."""
    rows = int(round((upper[1] - lower[1]) / (ROW * spacing)))
    pitch = (upper[1] - lower[1]) / rows
    columns = int(round((upper[0] - lower[0]) / spacing))
    j, i = np.meshgrid(np.arange(rows), np.arange(columns), indexing="ij")
    x = lower[0] + (i + 0.25 + 0.5 * (j % 2)) * spacing
    y = lower[1] + (j + 0.5) * pitch
    return np.stack([x, y], axis=-1).reshape(-1, 2)


def lattice_simulation(device, xy, scene: Scene, spacing: float, mesh=None, size=(1.0, 1.0), divisions=(32, 32)):
    """A simulation of particles at rest at the points ``xy`` of a rectangle (default: the unit plane)."""
    mesh = mesh if mesh is not None else rectangle(*size, *divisions)
    surface = Surface.from_mesh(mesh, device=device)
    face, bary = _locate_on_rectangle(*size, *divisions, xy)
    particles, state = particles_at(surface, scene, face, bary, np.zeros(len(xy), np.int32), spacing)
    return Simulation(surface, particles, state, scene)


def kernel_integral(samples, point: np.ndarray, h: float) -> float:
    r2 = np.sum((samples.x - point) ** 2, axis=1)
    return float(np.sum(np.where(r2 < h * h, samples.area * poly6_constant(h) * (h * h - r2) ** 3, 0.0)))


# --- samples ---------------------------------------------------------------------------------


def test_centroids_cover_each_triangle_with_its_area():
    corners = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]])
    x, area, owner = triangle_centroids(corners, 0.25)
    assert len(x) == 9 * 9 and np.all(owner == 0)  # the longest edge, sqrt(5), cut in 9
    np.testing.assert_allclose(area.sum(), 1.0)
    # the centroids' mean is the triangle's centroid (the midpoint rule integrates x exactly)
    np.testing.assert_allclose(x.mean(axis=0), corners[0].mean(axis=0), atol=1e-12)


def test_border_samples_hold_the_kernel_beyond_a_straight_border_and_round_a_corner():
    surface = Surface.from_mesh(plane(1.0, 32), device="cpu")
    h = 0.04
    samples = border_wall_samples(surface, h)
    # four strips h deep and four quarter-disc fans at the corners
    np.testing.assert_allclose(samples.area.sum(), 4.0 * h + np.pi * h * h, rtol=1e-3)
    # a point on the border line has half its kernel beyond it, a corner three quarters
    # (measured: 0.4995 to 0.5004 along the border, 0.741 at the corner, whose fan's chords and
    # centroids cut 1.2%)
    for x in np.linspace(0.1, 0.1 + h, 7):
        assert kernel_integral(samples, np.array([x, -0.5, 0.0]), h) == pytest.approx(0.5, rel=2e-3)
    assert kernel_integral(samples, np.array([-0.5, -0.5, 0.0]), h) == pytest.approx(0.75, rel=0.02)
    assert kernel_integral(samples, np.array([0.1, -0.5 + h, 0.0]), h) == 0.0
    # depth is the distance behind the line, inward points back at the fluid
    bottom = (samples.x[:, 1] < -0.5) & (np.abs(samples.x[:, 0]) < 0.5)
    np.testing.assert_allclose(samples.depth[bottom], -0.5 - samples.x[bottom, 1], atol=1e-12)
    np.testing.assert_allclose(samples.inward[bottom], [[0.0, 1.0, 0.0]] * bottom.sum(), atol=1e-12)


def test_obstacle_samples_lie_inside_the_solid_within_a_kernel_of_its_outline(device):
    spacing = 0.02
    scene = Scene(fluids=[Fluid()], obstacles=[Obstacle(kind="sphere", center=(0.0, 0.0, 0.0), radius=0.2)], wall="slip")
    xy = hexagonal_lattice((-0.1, 0.3), (0.1, 0.4), spacing)
    simulation = lattice_simulation(device, xy, scene, spacing)
    h = simulation.particles.smoothing_length
    samples = simulation.solver.walls.samples
    r = np.linalg.norm(samples.x, axis=1)
    ring = r < 0.5  # the rest are the plane's borders'
    assert ring.sum() > 0 and r[ring].max() < 0.2 and r[ring].min() > 0.2 - 1.25 * h
    # points on the outline: the samples integrate the kernel over the disc as a fine grid does,
    # to first order in their size since the outline cuts them anywhere (measured: 0.1% of rho0
    # on average along the outline, 3.3% at most)
    errors = []
    for angle in np.linspace(0.3, 1.2, 12):
        point = 0.2 * np.array([np.cos(angle), np.sin(angle), 0.0])
        grid = np.mgrid[-h:h:300j, -h:h:300j].reshape(2, -1).T + point[:2]
        r2 = np.sum((grid - point[:2]) ** 2, axis=1)
        exact = np.sum(np.where((r2 < h * h) & (np.linalg.norm(grid, axis=1) < 0.2),
                                poly6_constant(h) * (h * h - r2) ** 3, 0.0)) * (2 * h / 299) ** 2
        errors.append(kernel_integral(samples, point, h) - exact)
    assert abs(np.mean(errors)) < 0.005 and np.max(np.abs(errors)) < 0.04
    np.testing.assert_allclose(samples.inward[ring], samples.x[ring] / r[ring, None], atol=1e-5)


# --- density and forces at a wall --------------------------------------------------------------


def resting_layer(device, compression: float = 1.0, **scene_values):
    """A hexagonal lattice filling the bottom 0.2 of the unit plane, at rest, its particles'
    mass ``compression`` times what gives the rest density. Without gravity (which sets the
    default stiffness) the sound speed is 1 m/s."""
    spacing = 0.02
    xy = hexagonal_lattice((-0.5, -0.5), (0.5, -0.3), spacing)
    scene = Scene(fluids=[Fluid()], **{"wall": "slip", **scene_values})
    simulation = lattice_simulation(device, xy, scene, spacing)
    particles = simulation.particles
    if scene.gravity == (0.0, 0.0, 0.0):
        particles = _with_sound_speed(particles, 1.0)
    particles = dataclasses.replace(particles, fluid_mass=wp.array(
        particles.host_fluid.mass * compression, dtype=wp.float32, device=device))
    return Simulation(simulation.surface, particles, simulation.state, scene), xy, spacing


def test_particle_at_rest_next_to_a_wall_has_the_interior_density(device):
    simulation, xy, spacing = resting_layer(device)
    rho = simulation.state.particle_rho.numpy()
    rows = np.round((xy[:, 1] + 0.5) / (ROW * spacing) - 0.5).astype(int)
    assert rows.max() == 11
    middle = np.abs(xy[:, 0]) < 0.25
    interior = rho[middle & (rows == 4)].mean()
    # the first and second rows, a half and one and a half rows from the bottom border (measured:
    # 1.0% and 0.7% over the interior; 25.5% and 0.8% under it without the wall)
    for row in (0, 1):
        assert rho[middle & (rows == row)] == pytest.approx(interior, rel=0.02)


def test_compressed_fluid_released_against_a_wall_stays_off_it(device):
    # compressed 5%, with no gravity: the layer relaxes upwards, and the wall must hold its first
    # row where it was, half a row above the wall line, at the interior's density
    simulation, xy, spacing = resting_layer(device, compression=1.05, gravity=(0.0, 0.0, 0.0))
    rows = np.round((xy[:, 1] + 0.5) / (ROW * spacing) - 0.5).astype(int)
    middle = np.abs(xy[:, 0]) < 0.25
    first, interior = middle & (rows == 0), middle & (rows == 4)
    lowest = []
    for frame in range(12):
        simulation.advance_frame(frame)
        lowest.append(float(simulation.state.particle_x.numpy()[first, 1].min()) + 0.5)
    rho = simulation.state.particle_rho.numpy()
    # measured: the first row dips from 0.43 to 0.26 spacings above the line while the layer
    # relaxes (its wall pushes with its own pressure only: flowtex.walls.eval_wall_forces) and
    # is back at 0.41 after 0.5 s, its density 0.9997 of the interior's; without the wall it
    # falls onto the line (0.05 spacings) at 0.79 of the interior's density
    assert min(lowest) > 0.2 * spacing and lowest[-1] > 0.35 * spacing
    assert rho[first].mean() == pytest.approx(rho[interior].mean(), rel=0.02)


def test_wall_pushes_back_against_motion_into_it_and_slip_lets_motion_along_it_be(device):
    # the acceleration the motion adds to that of the layer at rest: the wall's resistance
    accels = {}
    for wall in ("slip", "no_slip"):
        for direction in ((0.0, 0.0), (0.0, -1.0), (1.0, 0.0)):
            simulation, xy, spacing = resting_layer(device, compression=1.05, gravity=(0.0, 0.0, 0.0), wall=wall)
            velocity = np.zeros((len(xy), 3))
            velocity[:, :2] = direction
            simulation.state.particle_v.assign(velocity)
            solver = simulation.solver
            solver.step(simulation.state, simulation.next_state, simulation.control)
            bottom = (xy[:, 1] < -0.5 + spacing) & (np.abs(xy[:, 0]) < 0.4)
            accels[wall, direction] = solver.particle_accel.numpy()[bottom, :2].mean(axis=0)
    accels = {(wall, direction): accel - accels[wall, (0.0, 0.0)] for (wall, direction), accel in accels.items()}
    # measured: moving into the wall adds 2.53 (slip) and 2.46 (no-slip) pushing out; along it
    # a slip wall adds nothing and a no-slip wall brakes with 0.39
    for wall in ("slip", "no_slip"):
        assert accels[wall, (0.0, -1.0)][1] > 0.0  # moving into the wall: pushed back out
    # moving along the wall: a slip wall takes nothing from it, a no-slip wall brakes it
    assert abs(accels["slip", (1.0, 0.0)][0]) < 1e-3 * abs(accels["slip", (0.0, -1.0)][1])
    assert accels["no_slip", (1.0, 0.0)][0] < -0.1 * abs(accels["no_slip", (0.0, -1.0)][1])


# --- no-slip channel ---------------------------------------------------------------------------

CHANNEL = dict(width=1.0, length=4.0, slug=3.0, viscosity=1.0, force=8.0, sound_speed=10.0, fps=20.0, frames=10)


def channel_run(device, wall: str) -> tuple[float, float]:
    """Poiseuille flow between the two long borders of a 4 x 1 rectangle, started from rest by a
    body force along it; returns the relative L2 velocity error against the transient series over
    every frame, in the middle third of the slug, and the middle's speed next to the walls over
    the centre speed at the end."""
    c = CHANNEL
    spacing = c["width"] / 10
    xy = hexagonal_lattice((-0.5 * c["slug"], -0.5), (0.5 * c["slug"], 0.5), spacing)
    scene = Scene(fluids=[Fluid(viscosity=c["viscosity"], drag=0.0)], gravity=(c["force"], 0.0, 0.0), fps=c["fps"],
                  meters_per_unit=1.0, wall=wall)
    mesh = rectangle(c["length"], c["width"], 64, 16)
    simulation = lattice_simulation(device, xy, scene, spacing, mesh=mesh, size=(c["length"], c["width"]),
                                    divisions=(64, 16))
    particles = _with_sound_speed(simulation.particles, c["sound_speed"])
    simulation = Simulation(simulation.surface, particles, simulation.state, scene)
    u_max = c["force"] * c["width"] ** 2 / (8.0 * c["viscosity"])
    errors = []
    for frame in range(c["frames"]):
        simulation.advance_frame(frame)
        x = simulation.state.particle_x.numpy() * simulation.surface.stats.length_unit
        v = simulation.state.particle_v.numpy() * simulation.surface.stats.length_unit
        middle = np.abs(x[:, 0] - x[:, 0].mean()) < 0.5
        y = x[middle, 1] + 0.5
        errors.append(v[middle, 0] - poiseuille_velocity(y, simulation.time, c["force"], c["viscosity"], c["width"]))
    near_wall = np.abs(np.abs(y - 0.5) - 0.5 + 0.5 / 12) < 0.3 / 12  # the rows next to the walls
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)) / u_max), float(v[middle][near_wall, 0].mean() / u_max)


def test_no_slip_walls_give_the_poiseuille_profile_and_slip_walls_do_not(device):
    error, wall_speed = channel_run(device, "no_slip")
    # measured: 6.3% over the transient with Morris's viscosity over its moment (10.2% with the
    # paper's Laplacian, whose weakness the validation case's frozen walls shared: 9.8%)
    assert error < 0.15
    # half a row from the wall the exact speed is 4 y/L (1 - y/L) u_max = 0.16 u_max (measured:
    # 0.20, 0.22 with the paper's Laplacian; 3.6 on slip walls, where the whole slug runs free)
    assert wall_speed < 0.3
    slip_error, slip_wall_speed = channel_run(device, "slip")
    assert slip_error > 5 * error and slip_wall_speed > 1.0


# --- the scene option, and scenes without walls ------------------------------------------------


def test_wall_option_is_checked_and_read_from_a_scene_file(tmp_path):
    assert Scene().wall == "slip"
    with pytest.raises(FlowtexError, match=r"wall = \"sticky\" is not allowed; must be one of none, slip, no_slip"):
        Scene(wall="sticky").validate()
    path = tmp_path / "scene.toml"
    path.write_text('wall = "no_slip"\n')
    assert load_scene(path).wall == "no_slip"


def test_closed_surface_without_obstacles_builds_no_wall_and_a_plane_walls_its_borders(device):
    surface = Surface.from_mesh(uv_sphere(1.0), device=device)
    spacing = 0.05
    face = np.arange(0, 400, 4)
    bary = np.full((len(face), 3), 1.0 / 3.0)
    particles, state = particles_at(surface, Scene(), face, bary, np.zeros(len(face), np.int32), spacing)
    simulation = Simulation(surface, particles, state, Scene())
    assert simulation.solver.walls is None and simulation.solver.diagnostics()["wall_samples"] == 0
    assert not any(name.startswith("wall") for name in simulation.passes)
    plane_lattice = hexagonal_lattice((-0.1, -0.1), (0.1, 0.1), spacing)
    assert lattice_simulation(device, plane_lattice, Scene(wall="none"), spacing).solver.walls is None
    simulation = lattice_simulation(device, plane_lattice, Scene(), spacing)  # slip walls by default
    assert simulation.solver.walls is not None
    assert simulation.solver.passes[1:3] == ["density", "wall_density"] and "wall_forces" in simulation.solver.passes


# --- a collapsing column never outruns its potential energy --------------------------------------


BORDER_CORNER = ((-0.5, -0.5), [])
# the column stands on one box and beside another, away from the mesh's borders
OBSTACLE_CORNER = ((-0.3, -0.2), [Obstacle(kind="box", lower=(-1.0, -1.0, -1.0), upper=(-0.3, 1.0, 1.0)),
                                  Obstacle(kind="box", lower=(-1.0, -1.0, -1.0), upper=(1.0, -0.2, 1.0))])
# A frictionless column's total energy may exceed its start by this share of the potential energy
# it released: the explicit step's error (measured below, flowtex.walls.total_energy).
ENERGY_MARGIN = 0.02


def collapse(device, corner, obstacles, fluid: Fluid, frames=24, time_step_factor=1.0):
    """A column 0.1 wide and 0.4 high of paint at rest in the corner ``corner`` of walls, let go;
    returns each frame's largest speed over sqrt(2 g dh), dh the highest particle's height above
    the corner's floor, and its total energy's rise since the start over the potential energy
    released (the most over the run)."""
    spacing = 0.02
    xy = hexagonal_lattice(corner, (corner[0] + 0.1, corner[1] + 0.4), spacing)
    scene = Scene(fluids=[fluid], obstacles=obstacles, fps=24.0, time_step_factor=time_step_factor)
    simulation = lattice_simulation(device, xy, scene, spacing)
    g = float(np.linalg.norm(simulation.gravity_world))
    drop = float(simulation.state.particle_x.numpy()[:, 1].max()) - corner[1] / simulation.surface.stats.length_unit
    bound = np.sqrt(2.0 * g * drop)
    # a step of no time evaluates the start's densities, whose compression the energy counts
    simulation.solver.step(simulation.state, simulation.next_state, simulation.control)
    start = total_energy(simulation)
    ratios, energies = [], []
    for frame in range(frames):
        simulation.advance_frame(frame)
        ratios.append(float(np.linalg.norm(simulation.state.particle_v.numpy(), axis=1).max()) / bound)
        energies.append(total_energy(simulation))
    released = max(start["potential"] - e["potential"] for e in energies)
    rise = np.array([e["total"] - start["total"] for e in energies]) / released
    return np.array(ratios), rise, simulation


def test_column_collapsing_beside_an_open_border_never_outruns_its_potential_energy(device):
    ratios, _, simulation = collapse(device, *BORDER_CORNER, Fluid())
    # measured: at most 0.33 of the bound (0.29 without walls: with the substrate's drag this
    # column does not reach the speeds a border used to inject; frictionless, below)
    assert ratios.max() < 1.0
    assert simulation.stats.lost_particles == 0


def test_column_collapsing_beside_obstacles_never_outruns_its_potential_energy(device):
    ratios, _, simulation = collapse(device, *OBSTACLE_CORNER, Fluid())
    # measured: at most 0.36 of the bound, where the obstacle guard alone let particles pinned on
    # the outline gather 1.26 times it
    assert ratios.max() < 1.0
    x = simulation.state.particle_x.numpy() * simulation.surface.stats.length_unit
    assert x[:, 0].min() >= -0.3 - 1e-5 and x[:, 1].min() >= -0.2 - 1e-5


@pytest.mark.parametrize("corner", [BORDER_CORNER, OBSTACLE_CORNER], ids=["border", "obstacles"])
def test_frictionless_column_collapsing_beside_walls_never_gains_energy(device, corner):
    # no drag and no viscosity: only the artificial viscosity, the walk and the guard take energy
    # out, and nothing may put any in. Measured, the most the total rose over the released
    # energy: border -0.012 (-0.012 at half the step), obstacles +0.008 (-0.023 at half the step:
    # the rise is the step's error). The wall forms that are no energy's gradient rose over the
    # margin: the sample's pressure mirrored from the particle +0.087 (border) and +1.02
    # (obstacles), interpolated from the fluid round it (Adami 2012) +0.050 and +0.070, and
    # without walls the border launched particles, +31
    _, rise, simulation = collapse(device, *corner, Fluid(drag=0.0))
    assert rise.max() < ENERGY_MARGIN
    assert simulation.stats.lost_particles == 0


def test_energy_indicator_catches_the_step_error_of_an_impact_and_not_a_shorter_step(device):
    # The frictionless column hits the obstacles' floor in its third frame. At the full step the
    # total energy (flowtex.walls.total_energy) rose from 3.68 at the end of frame 0 to 6.69 at
    # frame 2, so the kinetic energy reached 1.04 times what gravity and compression gave it since
    # frame 0, and the report's indicator must say so; at half the step it fell (3.63 to 3.31),
    # and the indicator read 0.96 with no warning. Dividing the compression energy by each
    # particle's pressure moment changed neither (it is a few percent of the energy here).
    full = collapse(device, *OBSTACLE_CORNER, Fluid(drag=0.0), frames=3)[2].bounds
    half = collapse(device, *OBSTACLE_CORNER, Fluid(drag=0.0), frames=3, time_step_factor=0.5)[2].bounds
    assert full.energy_ratio > ENERGY_RATIO_LIMIT and "energy" in full.warned
    assert half.energy_ratio < ENERGY_RATIO_LIMIT and not half.warned


def test_sorted_cells_add_the_same_walls_as_neighbour_lists(device):
    # the GPU's search sums in cell order: the walls' passes must find each particle's sums there
    simulation, xy, spacing = resting_layer(device, compression=1.05, wall="no_slip")
    simulation.state.particle_v.assign(np.tile([0.3, -0.2, 0.0], (len(xy), 1)))
    results = []
    for search in ("lists", "cells"):
        solver = SolverNeighbor(simulation.surface, simulation.particles, search=search,
                                walls=simulation.solver.walls)
        solver.step(simulation.state, simulation.next_state, simulation.control)
        results.append((simulation.state.particle_rho.numpy().copy(), solver.particle_accel.numpy().copy()))
    (rho_lists, accel_lists), (rho_cells, accel_cells) = results
    near = np.linalg.norm(accel_lists, axis=1) > 0.0
    assert rho_lists.max() > 1.04 * 1000.0  # compressed, with the wall's share
    np.testing.assert_allclose(rho_cells, rho_lists, rtol=1e-5)
    np.testing.assert_allclose(accel_cells, accel_lists, rtol=1e-3, atol=1e-4 * np.abs(accel_lists).max())
    assert near.any()
