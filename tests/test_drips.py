"""Drips that fall (issue 17, deliverable 5): the force balance that detaches a film, the flight
under gravity, the landing found by a mesh ray query, and scenes that cannot drip building nothing.

The scene is two horizontal plates: a small one 0.3 units up and a large one below it, facing
up. Fluid under the small plate (its normal facing down) must fall onto the large one; fluid on
top of it (facing up) must stay.
"""

import dataclasses
import math

import numpy as np
import pytest

from flowtex.mesh_io import MeshData
from flowtex.particles import particles_at, seed_particles
from flowtex.primitives import plane, rectangle
from flowtex.report import measurements
from flowtex.scene import Fluid, Scene, Source
from flowtex.simulation import Simulation
from flowtex.sph import poly6_constant
from flowtex.surface import Surface

UPPER_HEIGHT = 0.3


def two_plates(upper_faces_down: bool, tilt_degrees: float = 0.0) -> tuple[MeshData, int]:
    """The small plate (0.4 across, at UPPER_HEIGHT, faces first) over the large one (1.2 across,
    at 0, facing up), each in its half of the UV square; the small plate's normal points down
    when ``upper_faces_down``, tilted by ``tilt_degrees`` about x. Returns the mesh and the
    small plate's face count."""
    upper, lower = plane(size=0.4, divisions=4, upright=False), plane(size=1.2, divisions=8, upright=False)
    if upper_faces_down:
        upper.faces[:] = upper.faces[:, ::-1]
        upper.face_uvs[:] = upper.face_uvs[:, ::-1]
    angle = math.radians(tilt_degrees)
    turn = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(angle), -math.sin(angle)], [0.0, math.sin(angle), math.cos(angle)]])
    upper_points = upper.points @ turn.T + [0.0, UPPER_HEIGHT, 0.0]
    face_uvs = np.concatenate([upper.face_uvs * [0.5, 1.0], lower.face_uvs * [0.5, 1.0] + [0.5, 0.0]])
    mesh = dataclasses.replace(
        lower, points=np.concatenate([upper_points, lower.points]),
        faces=np.concatenate([upper.faces, lower.faces + len(upper.points)]).astype(np.int32),
        face_uvs=face_uvs, face_part=np.zeros(len(face_uvs), dtype=np.int32),
        face_material=np.zeros(len(face_uvs), dtype=np.int32))
    return mesh, len(upper.faces)


ON_THE_SMALL_PLATE = Source(kind="uv_rect", rect=(0.1, 0.2, 0.4, 0.8))


def run(mesh: MeshData, frames: int, fluids=(Fluid(name="paint", source=ON_THE_SMALL_PLATE, adhesion=5.0),)):
    """Fluid on the small plate (the left half of UV), simulated for ``frames`` frames."""
    scene = Scene(fluids=list(fluids), particle_count=120, fps=24.0)
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    for frame in range(2, frames + 2):
        simulation.advance_frame(frame)
    return simulation, particles


def test_fluid_under_a_plate_falls_onto_the_plate_below_and_joins_it():
    mesh, upper_faces = two_plates(upper_faces_down=True)
    simulation, _ = run(mesh, frames=8)  # a 0.2 m fall takes 0.2 s, 5 frames
    state = simulation.state
    count = state.particle_count
    assert "drips" in simulation.passes
    assert simulation.drips.counts(state) == {"detached": count, "landed": count, "lost": 0, "in_flight": 0}
    face = state.particle_face.numpy()
    assert np.all(face >= upper_faces)  # every particle on the lower plate
    x = state.particle_x.numpy()
    np.testing.assert_allclose(x[:, 1], 0.0, atol=1e-6)
    v = state.particle_v.numpy()
    np.testing.assert_allclose(v[:, 1], 0.0, atol=1e-5)  # velocity in the plate's plane (flat: smooth = face)
    assert measurements(simulation, _NoBaker())["steps"]["drips"]["landed"] == count


def test_particles_in_flight_are_left_out_of_the_sph_sums():
    """A frame after leaving the plate the fluid is a falling cloud still closer together than
    h: in flight each particle's density is its own mass's alone, and no one lists it."""
    mesh, _ = two_plates(upper_faces_down=True)
    simulation, particles = run(mesh, frames=1)
    state = simulation.state
    assert np.all(state.particle_airborne.numpy() == 1)
    simulation.advance_frame(3)
    solver = simulation.solver
    assert solver.neighbor_count.numpy().max() == 0
    own = particles.host_fluid.mass[0] * poly6_constant(particles.smoothing_length) * particles.smoothing_length**6
    np.testing.assert_allclose(simulation.state.particle_rho.numpy(), own, rtol=1e-5)


def test_fluid_on_top_of_a_plate_stays_and_no_drip_pass_is_built():
    mesh, upper_faces = two_plates(upper_faces_down=False)
    simulation, _ = run(mesh, frames=4)
    assert simulation.drips is None and "drips" not in simulation.passes
    assert simulation.state.particle_airborne is None
    assert np.all(simulation.state.particle_face.numpy() < upper_faces)


@pytest.mark.parametrize("tilt, drips", [(50.0, True), (68.0, False)])
def test_an_underside_drips_when_gravity_pulls_it_off_harder_than_adhesion_holds(tilt, drips):
    """Adhesion 5 m/s^2 against g cos(tilt) = 6.3 m/s^2 at 50 degrees from straight down (drips)
    and 3.7 m/s^2 at 68 degrees (held): the critical tilt is acos(5 / 9.81) = 59.3 degrees. A
    second fluid of no adhesion beside it drips at any tilt, so the pass runs in both cases."""
    mesh, upper_faces = two_plates(upper_faces_down=True, tilt_degrees=tilt)
    fluids = [Fluid(name="paint", source=ON_THE_SMALL_PLATE, adhesion=5.0, drag=1.0e4),
              Fluid(name="water", source=ON_THE_SMALL_PLATE, adhesion=0.0, drag=1.0e4)]
    simulation, particles = run(mesh, frames=1, fluids=fluids)
    phase = simulation.state.particle_airborne.numpy()
    fluid = particles.particle_fluid.numpy()
    assert np.all(phase[fluid == 1] != 0)
    assert np.all(phase[fluid == 0] != 0) if drips else np.all(phase[fluid == 0] == 0)


def test_a_fluid_with_no_adhesion_given_clings_under_a_plate_and_builds_no_pass():
    mesh, upper_faces = two_plates(upper_faces_down=True)
    simulation, _ = run(mesh, frames=2, fluids=[Fluid(name="paint", source=ON_THE_SMALL_PLATE)])
    assert simulation.drips is None and "drips" not in simulation.passes
    assert np.all(simulation.state.particle_face.numpy() < upper_faces)


def test_adhesion_stronger_than_gravity_holds_fluid_under_a_plate_and_builds_no_pass():
    mesh, upper_faces = two_plates(upper_faces_down=True)
    simulation, _ = run(mesh, frames=2, fluids=[Fluid(name="paint", source=ON_THE_SMALL_PLATE, adhesion=12.0)])
    assert simulation.drips is None
    assert np.all(simulation.state.particle_face.numpy() < upper_faces)


def folded_sheet() -> MeshData:
    """A 2 x 1 sheet folded at a right angle: its first half a top facing up (x from -1 to 0, y = 0),
    its second a side facing +x (x = 0, y from 0 to -1), sharing the convex edge x = y = 0."""
    sheet = rectangle(2.0, 1.0, 8, 4)
    u, w = sheet.points[:, 0].copy(), sheet.points[:, 1].copy()
    top = u <= 0.0
    sheet.points[:] = np.where(top[:, None], np.stack([u, 0 * u, -w], axis=1), np.stack([0 * u, -u, -w], axis=1))
    return sheet


@pytest.mark.parametrize("speed, flies", [(3.0, True), (0.6, False)])
def test_a_film_running_over_a_sharp_edge_flies_off_when_its_turn_needs_more_than_adhesion(speed, flies):
    """Over the fold's 90-degree edge the path turns by pi/2 within h, which needs |v|^2 (pi/2) / h
    towards the surface; with h = 0.1 units and adhesion 8 m/s^2 (13.9 units/s^2 at 1.73 units
    to the metre), the critical speed is 0.94 units/s. Started 0.01 units before the edge, the
    adhesion's retention along the surface (flowtex/adhesion.py) slows a film to
    sqrt(v^2 - 2 a 0.01): 3 arrives at 2.95 and flies off, 0.6 at 0.29 goes round the edge and,
    held less than gravity pulls (8 < 9.81), runs down the side."""
    mesh = folded_sheet()
    surface = Surface.from_mesh(mesh, device="cpu")
    scene = Scene(fluids=[Fluid(name="paint", adhesion=8.0, drag=0.0)], particle_count=1)
    flat = rectangle(2.0, 1.0, 8, 4)
    corners = flat.points[flat.faces][:, :, :2]
    start = np.array([-0.01, 0.0])
    edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=2)
    coefficients = np.linalg.solve(edges, start - corners[:, 0])
    bary = np.column_stack([1.0 - coefficients.sum(axis=1), coefficients])
    face = int(np.flatnonzero(np.all(bary >= -1e-9, axis=1))[0])
    particles, state = particles_at(surface, scene, np.array([face]), bary[face:face + 1], np.zeros(1, np.int32), 0.05)
    state.particle_v.assign(np.array([[speed, 0.0, 0.0]], dtype=np.float32))
    simulation = Simulation(surface, particles, state, scene)
    assert "drips" in simulation.passes  # built for the crease: nothing faces down
    for frame in range(2, 10):
        simulation.advance_frame(frame)
    assert simulation.drips.counts(simulation.state)["detached"] == int(flies)
    if not flies:
        assert simulation.state.particle_x.numpy()[0, 1] < -0.05  # running down the side


class _NoBaker:
    """What report.measurements reads from a baker, for a run that bakes nothing."""

    @staticmethod
    def dye_conservation() -> dict:
        return {}


def test_a_run_with_drips_restored_from_its_checkpoint_continues_bit_for_bit():
    mesh, _ = two_plates(upper_faces_down=True)
    simulation, _ = run(mesh, frames=2)
    saved = simulation.checkpoint()
    for frame in range(4, 7):
        simulation.advance_frame(frame)
    again, _ = run(mesh, frames=0)
    again.restore(saved)
    for frame in range(4, 7):
        again.advance_frame(frame)
    for mine, theirs in zip(simulation.state.arrays(), again.state.arrays()):
        np.testing.assert_array_equal(mine.numpy(), theirs.numpy())
    assert simulation.drips.counts(simulation.state) == again.drips.counts(again.state)
    assert len(simulation.state.arrays()) == 6  # the phases are saved with the state
