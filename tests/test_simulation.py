"""Simulation: fluid under gravity settles where a closed surface is lowest, stays on the surface,
runs only the passes its scene needs, respects obstacles, and is deterministic and unit-free."""

import dataclasses
import functools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from flowtex.mesh_io import load_mesh
import flowtex.particles
from flowtex.particles import close_pairs, seed_particles, surface_points
from flowtex.primitives import plane, uv_sphere
from flowtex.scene import Fluid, Obstacle, Rotation, Scene, Source
from flowtex.simulation import Simulation
from flowtex.solvers.neighbor import SolverNeighbor
from flowtex.surface import Surface

FPS = 24.0


def small_scene(**overrides) -> Scene:
    values = dict(particle_count=300, fps=FPS, frames=12, resolution=64, seed=0)
    values.update(overrides)
    return Scene(**values)


def start(surface: Surface, scene: Scene) -> Simulation:
    particles, state = seed_particles(surface, scene)
    return Simulation(surface, particles, state, scene)


def run_frames(simulation: Simulation, frames: int, after_frame=None) -> Simulation:
    for frame in range(frames):
        simulation.advance_frame(frame)
        if after_frame is not None:
            after_frame(simulation)
    return simulation


def host_state(simulation: Simulation) -> dict[str, np.ndarray]:
    state = simulation.state
    names = ("particle_face", "particle_bary", "particle_x", "particle_v", "particle_rho")
    # copies: on the CPU .numpy() is a view, and the solver swaps and reuses the state buffers
    return {name: array.numpy().copy() for name, array in zip(names, state.arrays())}


def mesh_positions(simulation: Simulation) -> np.ndarray:
    """Particle positions in the mesh's own units, which the scenes here speak (the simulation
    runs in the surface's units)."""
    return simulation.state.particle_x.numpy() * simulation.surface.stats.length_unit


def assert_particles_on_surface(simulation: Simulation) -> None:
    """The NaN sweep, and the State invariants: a walkable face, barycentrics in [0, 1] summing
    to one, x at those barycentrics, v tangent to the smooth surface there."""
    surface = simulation.surface
    state = host_state(simulation)
    for name, values in state.items():
        assert np.isfinite(values).all(), f"{name} has non-finite values"
    face, bary = state["particle_face"], state["particle_bary"]
    assert np.isin(face, surface.walkable_faces).all()
    assert bary.min() >= -1e-6
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(state["particle_x"], surface_points(surface, face, bary),
                               atol=1e-5 * surface.stats.diagonal)
    v = state["particle_v"]
    normal_part = np.abs(np.einsum("nd,nd->n", v, surface.smooth_normals(face, bary)))
    assert np.all(normal_part <= 1e-5 * np.linalg.norm(v, axis=1) + 1e-9 * surface.stats.diagonal)


# --- fluid released on a sphere ----------------------------------------------------------------

# 3 s: the fluid reaches the bottom in about 1.5 s and has settled by 2.5 s, but for a particle
# that starts next to the top, where the smooth sphere is level (an unstable equilibrium: it
# creeps off at a rate g / (drag r) = 2.3/s): with seeds 0 to 3, two of them were still on the
# way down at 2.5 s, none at 3 s. (The walk that followed the polyhedron pushed them off the
# pole vertex's cone sooner.)
POOLING_FRAMES = 72


@functools.cache
def released_on_sphere(device: str):
    """400 particles of paint from the top of a unit sphere, after POOLING_FRAMES frames; and
    the particle positions they started from."""
    surface = Surface.from_mesh(uv_sphere(1.0), device=device)
    scene = small_scene(particle_count=400, frames=POOLING_FRAMES)
    simulation = start(surface, scene)
    start_x = mesh_positions(simulation)
    return run_frames(simulation, POOLING_FRAMES), start_x


def test_fluid_released_on_a_sphere_pools_at_the_bottom(device):
    simulation, start_x = released_on_sphere(device)
    scene, particles = simulation.scene, simulation.particles
    x = mesh_positions(simulation)
    speed = np.linalg.norm(simulation.state.particle_v.numpy(), axis=1)

    assert start_x[:, 1].mean() > 0.8
    assert x[:, 1].mean() < -0.8
    assert np.mean(x[:, 1] < -0.5) > 0.9
    # At rest the fluid covers the area it started on (scene.coverage of the sphere, at its
    # rest density), now around the south pole: a cap of height 2 coverage r, reaching up to
    # y = -(1 - 2 coverage) r = -0.76 r. Allow two spacings for the ragged free edge
    # (measured: highest particle at y = -0.79 r, the pool a little compressed).
    rim = -(1.0 - 2.0 * scene.coverage)
    assert x[:, 1].max() < rim + 2.0 * particles.spacing * simulation.surface.stats.length_unit
    # settled: far slower than the speed at which paint runs down a wall (measured: 1.4%)
    terminal_speed = float(particles.host_fluid.terminal_speed[0])
    assert speed.mean() < 0.05 * terminal_speed


def test_run_loses_no_particle_stays_finite_and_within_the_cfl_limit(device):
    simulation, _ = released_on_sphere(device)

    assert simulation.stats.steps >= POOLING_FRAMES
    assert simulation.stats.lost_particles == 0
    assert simulation.stats.cfl_max < 1.0
    assert_particles_on_surface(simulation)


@pytest.mark.parametrize("name", [
    "spot_triangulated.obj",  # 288 UV seam edges between 13 islands
    "capsule.obj",  # 200 degenerate slivers at the poles
    "torus.obj",  # genus one, with UVs made by xatlas
])
def test_fluid_stays_on_seamed_degenerate_and_holed_meshes(device, shared_meshes, name):
    surface = Surface.from_mesh(load_mesh(shared_meshes / name), device=device)
    simulation = start(surface, small_scene())
    start_x = simulation.state.particle_x.numpy().copy()
    run_frames(simulation, 12)

    assert simulation.stats.lost_particles == 0
    assert simulation.stats.cfl_max < 1.0
    assert_particles_on_surface(simulation)
    # ... while it ran down under gravity
    moved = np.linalg.norm(simulation.state.particle_x.numpy() - start_x, axis=1)
    assert np.median(moved) > 2.0 * simulation.particles.spacing


def test_fluid_running_down_an_open_box_collects_on_its_rim_without_falling_off(device, shared_meshes):
    # the box spans [-1, 1]^3 with its open side at y = -1; the paint starts on the +x side
    surface = Surface.from_mesh(load_mesh(shared_meshes / "cube_no_bottom.obj"), device=device)
    assert surface.stats.border_edge_count == 8
    scene = small_scene(fluids=[Fluid(source=Source(kind="sphere", center=(1.0, 0.5, 0.0), radius=0.5))])
    simulation = run_frames(start(surface, scene), 36)
    x = mesh_positions(simulation)

    assert simulation.stats.lost_particles == 0
    assert_particles_on_surface(simulation)
    # all of it ran down (measured: highest particle at y = -0.77) and rests on the rim wall
    assert x[:, 1].max() < -0.5
    assert x[:, 1].min() >= -1.0 - 1e-5
    assert x[:, 1].min() < -1.0 + 1e-4


def test_fluid_on_a_slanted_open_border_runs_along_it_into_the_low_corner_and_settles(device):
    # the upright square turned 20 degrees about Z: its bottom border slopes down towards x = -0.5
    # (in the square's own frame), where the fluid must collect
    turn = np.radians(20.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn), 0.0], [np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    mesh = plane(1.0, 32)
    surface = Surface.from_mesh(dataclasses.replace(mesh, points=mesh.points @ rotation.T), device=device)
    scene = small_scene(particle_count=100,
                        fluids=[Fluid(source=Source(kind="sphere", center=tuple(rotation @ [0.3, 0.2, 0.0]), radius=0.1))])
    simulation = run_frames(start(surface, scene), 72)
    x = mesh_positions(simulation) @ rotation
    speed = np.linalg.norm(simulation.state.particle_v.numpy(), axis=1)

    assert simulation.stats.lost_particles == 0
    # the border's wall samples (the default wall = "slip") hold it off the border line, where
    # without them the walk's slip held most of it (measured after 3 s: 1.2% of the particles on
    # the line, mean x = -0.36 and mean speed 0.014 of the terminal speed; with wall = "none"
    # 62% on the line, mean x = -0.29, 0.002)
    assert np.mean(x[:, 1] < -0.5 + 1e-4) < 0.1
    assert x[:, 0].mean() < -0.25
    terminal_speed = float(simulation.particles.host_fluid.terminal_speed[0])
    assert speed.mean() < 0.05 * terminal_speed


# --- passes ------------------------------------------------------------------------------------


def test_inviscid_scene_without_obstacles_runs_neither(device, monkeypatch):
    surface = Surface.from_mesh(plane(1.0, 16), device=device)
    scene = small_scene(fluids=[Fluid(viscosity=0.0)], obstacles=[])
    simulation = start(surface, scene)

    assert "viscosity" not in simulation.passes and "viscosity" not in simulation.solver.passes
    assert "obstacles" not in simulation.passes and "obstacles" not in simulation.solver.passes
    assert "rotation" not in simulation.passes
    assert simulation.obstacles is None

    def must_not_run(*args, **kwargs):
        raise AssertionError("the viscosity pass ran for an inviscid fluid")

    monkeypatch.setattr(SolverNeighbor, "eval_viscosity_force", must_not_run)
    run_frames(simulation, 2)
    assert simulation.stats.steps > 0


def test_viscous_scene_with_an_obstacle_runs_both_every_step(device, monkeypatch):
    surface = Surface.from_mesh(plane(1.0, 16), device=device)
    scene = small_scene(fluids=[Fluid(viscosity=1e-3)],
                        obstacles=[Obstacle(kind="sphere", center=(0.0, -0.3, 0.0), radius=0.1)])
    simulation = start(surface, scene)

    assert "viscosity" in simulation.passes and "viscosity" in simulation.solver.passes
    assert "obstacles" in simulation.passes
    # each pass in the order it runs: forces before integration, obstacles right after it
    assert simulation.passes.index("viscosity") < simulation.passes.index("integrate") \
        == simulation.passes.index("obstacles") - 1
    assert "rotation" not in simulation.passes

    if device != "cpu":
        return  # a GPU replays each step as a CUDA graph, with no Python call to count

    calls = {"viscosity": 0, "obstacles": 0}

    def counted(name, method):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return method(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(SolverNeighbor, "eval_viscosity_force", counted("viscosity", SolverNeighbor.eval_viscosity_force))
    monkeypatch.setattr(simulation.obstacles, "enforce", counted("obstacles", simulation.obstacles.enforce))
    run_frames(simulation, 2)
    assert calls == {"viscosity": simulation.stats.steps, "obstacles": simulation.stats.steps}


def test_turning_model_adds_the_rotation_pass(device):
    surface = Surface.from_mesh(plane(1.0, 16), device=device)
    simulation = start(surface, small_scene(rotation=Rotation(axis=(0.0, 0.0, 1.0), degrees_per_second=90.0)))

    assert simulation.passes[-1] == "rotation"
    assert "rotation" not in simulation.solver.passes


# --- obstacles ---------------------------------------------------------------------------------


# the scene's positions are in mesh units whatever the mesh's size (the simulation's are not)
@pytest.mark.parametrize("size", [1.0, 1.0e4])
def test_fluid_poured_onto_an_obstacle_flows_around_it_without_entering(device, size):
    # upright square in XY; a disc of radius 0.15 at its centre, paint in a disc above it
    surface = Surface.from_mesh(plane(size, 32), device=device)
    radius = 0.15 * size
    scene = small_scene(fluids=[Fluid(source=Source(kind="sphere", center=(0.0, 0.3 * size, 0.0), radius=0.12 * size))],
                        obstacles=[Obstacle(kind="sphere", center=(0.0, 0.0, 0.0), radius=radius)])
    simulation = start(surface, scene)
    closest = []
    run_frames(simulation, 30, lambda s: closest.append(np.linalg.norm(mesh_positions(s), axis=1).min()))

    # never inside, to float32 rounding of the positions
    assert min(closest) >= radius * (1.0 - 1e-5)
    # ... and not because it stayed away: it slid along the outline and passed below it
    assert min(closest) < radius + simulation.particles.spacing * surface.stats.length_unit
    assert np.mean(mesh_positions(simulation)[:, 1] < -radius) > 0.5
    assert simulation.stats.lost_particles == 0


def test_fluid_whose_source_overlaps_an_obstacle_is_not_held_inside_it(device):
    # enforce_obstacles sends a particle back to where it was, so one that started inside a
    # solid would stay there for good: seeding must leave the solid empty
    surface = Surface.from_mesh(plane(1.0, 32), device=device)
    center, radius = np.array([0.0, 0.2, 0.0]), 0.1
    scene = small_scene(fluids=[Fluid(source=Source(kind="sphere", center=tuple(center), radius=0.2))],
                        obstacles=[Obstacle(kind="sphere", center=tuple(center), radius=radius)])
    simulation = run_frames(start(surface, scene), 12)

    inside = np.linalg.norm(mesh_positions(simulation) - center, axis=1) < radius
    assert inside.sum() == 0


def test_particle_falling_onto_a_box_corner_stops_without_gaining_energy(device):
    # one frictionless particle 0.02 above a box's top, 1e-4 inside its left side: where its
    # steps end the left side is nearer than the top, so the normal there takes nothing from
    # the falling velocity
    surface = Surface.from_mesh(plane(1.0, 16), device=device)
    source = Source(kind="sphere", center=(0.0, 0.3, 0.0), radius=0.05)
    scene = small_scene(particle_count=1, fluids=[Fluid(drag=0.0, source=source)])
    particles, state = seed_particles(surface, scene)
    x0 = state.particle_x.numpy()[0] * surface.stats.length_unit
    top = x0[1] - 0.02
    box = Obstacle(kind="box", lower=(x0[0] - 1e-4, top - 0.3, -1.0), upper=(x0[0] + 0.3, top, 1.0))
    scene = dataclasses.replace(scene, obstacles=[box])
    # its mass made again with the box's wall in its kernel, so it starts at rest density
    particles, state = flowtex.particles.particles_at(surface, scene, state.particle_face.numpy(),
                                                      state.particle_bary.numpy(), np.zeros(1, np.int32),
                                                      particles.spacing)
    simulation = Simulation(surface, particles, state, scene)
    g = float(np.linalg.norm(simulation.gravity_world))
    energy, inside = [], []

    def record(s):
        x, v = s.state.particle_x.numpy()[0], s.state.particle_v.numpy()[0]
        # kinetic energy over the potential energy released so far [simulation units]
        energy.append((float(v @ v) / 2.0, g * (x0[1] / surface.stats.length_unit - float(x[1]))))
        inside.append(bool(simulation.obstacles.inside(np.array([0]), s.state.particle_bary.numpy(), x[None])[0]))

    run_frames(simulation, 24, record)
    kinetic, released = np.array(energy).T

    # it never gains energy: the kinetic energy stays within what its fall released, where it
    # grew as g t when the corner kept the falling velocity while the particle stayed put (it
    # was 13.9 after 1 s). With the box's wall the particle, 1e-4 from the box's side, is pushed
    # off the corner and falls past it (measured: 0.72 below its start after 1 s; the kinetic
    # energy at most 1.034 of the released, in the second frame, where the wall turns the fall
    # sideways: the explicit steps' error on its stiff push; 1.0 or less from the fourth on)
    assert np.all(kinetic <= 1.05 * released)
    assert not any(inside)


# --- determinism and units ---------------------------------------------------------------------


def test_same_seed_gives_the_same_state_and_another_seed_does_not(device):
    surface = Surface.from_mesh(uv_sphere(1.0), device=device)
    first = host_state(run_frames(start(surface, small_scene(seed=3)), 6))
    again = host_state(run_frames(start(surface, small_scene(seed=3)), 6))
    other = host_state(run_frames(start(surface, small_scene(seed=4)), 6))

    for name in first:
        np.testing.assert_array_equal(first[name], again[name], err_msg=name)
    assert np.abs(first["particle_x"] - other["particle_x"]).max() > 0.1


def test_close_pairs_cut_into_slabs_are_the_pairs_of_one_tree():
    rng = np.random.default_rng(5)
    points = rng.random((4000, 3))
    # points that share an x, on a slab's edge among them, and pairs spanning several slabs
    points[:200, 0] = np.round(points[:200, 0], 1)
    rank = rng.permutation(len(points))
    with ThreadPoolExecutor(max_workers=2) as pool:
        def found(slabs):
            chunks = close_pairs(points, 0.06, rank, pool, slabs)
            earlier = np.concatenate([c[0] for c in chunks])
            later = np.concatenate([c[1] for c in chunks])
            assert np.all(rank[earlier] < rank[later])
            return sorted(zip(earlier.tolist(), later.tolist()))

        one_tree = found(1)
        assert len(one_tree) > 5000
        assert found(7) == one_tree and found(64) == one_tree


def test_seeding_through_slabs_places_the_same_particles(monkeypatch):
    surface = Surface.from_mesh(uv_sphere(1.0), device="cpu")
    scene = small_scene(particle_count=2000)
    _, whole = seed_particles(surface, scene)
    monkeypatch.setattr(flowtex.particles, "SLAB_MIN_POINTS", 0)
    _, slabbed = seed_particles(surface, scene)
    for name in ("particle_face", "particle_bary", "particle_x"):
        np.testing.assert_array_equal(getattr(whole, name).numpy(), getattr(slabbed, name).numpy(), err_msg=name)


def test_motion_on_a_sphere_modelled_in_millimetres_is_the_same_up_to_scale(device):
    metre = Surface.from_mesh(uv_sphere(1.0), device=device)
    millimetre = Surface.from_mesh(uv_sphere(1000.0), device=device)
    small, large = start(metre, small_scene()), start(millimetre, small_scene())
    start_x = mesh_positions(small)
    np.testing.assert_allclose(mesh_positions(large) / 1000.0, start_x, atol=1e-6)

    run_frames(small, 12)
    run_frames(large, 12)

    # half a second of running down the sphere: most particles moved a tenth of the radius
    assert np.median(np.linalg.norm(mesh_positions(small) - start_x, axis=1)) > 0.1
    # the same substeps, and the same particle paths (measured: 1e-6 of the radius apart)
    assert large.stats.substeps_per_frame == small.stats.substeps_per_frame
    np.testing.assert_allclose(mesh_positions(large) / 1000.0, mesh_positions(small), atol=1e-4)
    velocity_large, velocity_small = (s.state.particle_v.numpy() * s.surface.stats.length_unit for s in (large, small))
    np.testing.assert_allclose(velocity_large / 1000.0, velocity_small, atol=1e-3)
    np.testing.assert_array_equal(large.state.particle_face.numpy(), small.state.particle_face.numpy())
