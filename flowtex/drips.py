"""Drips that fall: particles the surface cannot hold leave it, fly under gravity and land where they hit.

A particle of the film is held to the surface by its fluid's ``adhesion`` a_adh [m/s^2] times
the wettability w under it (the scene's map, 1 without one; :mod:`flowtex.adhesion`, which
gives the same number its meaning along the surface): the largest acceleration towards the
surface the film's attachment can supply (per unit mass).
Staying on the smooth surface (outward unit normal n, normal curvature kappa along the
velocity v) needs an acceleration towards it of

    a_needed = g . n + |v|^2 kappa,

gravity's pull away from the surface plus the centripetal acceleration of a path that bends
with a convex surface. The particle detaches when a_needed > w a_adh (a force balance along n).
With a_adh = 0 every surface that faces down at all drips; on a ceiling (g . n = |g|) any
a_adh below |g| drips. kappa is the larger of the smooth surface's curvature (the derivative
of the interpolated corner normals along v) and, where the step crossed a crease (corner
normals split, edges sharper than surface.SMOOTHING_ANGLE_DEGREES), the crease's angle over
the smoothing length h: a film cannot turn more sharply than it is resolved.

In flight a particle is a point under gravity alone (no drag, no SPH: it is left out of the
neighbour lists while airborne); each step it moves along v dt after v += g dt, and a ray
query against the mesh (``wp.Mesh``, ``wp.mesh_query_ray``) over that segment finds where it
lands. Hitting a face from its front side (the side its normal points to), it joins the surface
there: face, barycentrics of the hit, velocity projected onto the smooth surface's tangent plane. Hitting a face
from behind (an open sheet's back, which carries no fluid in flowtex) or leaving the mesh's
bounding box grown by half its diagonal, it is lost to the scene: it stays where it was and no
longer moves, counts or bakes.

``State.particle_airborne`` holds each particle's phase (ON_SURFACE, IN_FLIGHT, LOST); in flight
``particle_x`` and ``particle_v`` are its 3D position and velocity, and ``particle_face`` and
``particle_bary`` keep the place it left, so every kernel that reads a face stays in range.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from flowtex.adhesion import wettability_at, wettability_map
from flowtex.particles import ParticleModel
from flowtex.scene import Scene
from flowtex.solvers.walk import smooth_normal
from flowtex.state import Control, State
from flowtex.surface import SMOOTHING_ANGLE_DEGREES, Surface, SurfaceArrays, point_on_face
from flowtex.uv_maps import UvMap

ON_SURFACE = wp.constant(0)
IN_FLIGHT = wp.constant(1)
LOST = wp.constant(2)
# a ray starts this many smoothing lengths along its way, so it does not hit the face it leaves
RAY_START_OFFSET = 1.0e-4


@wp.func
def smooth_curvature(surface: SurfaceArrays, face: int, bary: wp.vec3, direction: wp.vec3):
    """Normal curvature of the smooth surface along the unit tangent ``direction``: t . dN/ds / |N|
    with N the corner normals interpolated, not normalised (positive where the surface is
    convex, 1/R on a sphere)."""
    grad = surface.face_bary_grad[face]
    corner = surface.face_corner_normal
    interpolated = bary[0] * corner[face, 0] + bary[1] * corner[face, 1] + bary[2] * corner[face, 2]
    dn = wp.dot(grad[0], direction) * corner[face, 0] + wp.dot(grad[1], direction) * corner[face, 1] \
        + wp.dot(grad[2], direction) * corner[face, 2]
    return wp.dot(direction, dn) / wp.length(interpolated)


@wp.kernel
def move_drips(
    surface: SurfaceArrays,
    mesh: wp.uint64,
    particle_fluid: wp.array(dtype=wp.int32),
    fluid_adhesion: wp.array(dtype=float),
    wettability: UvMap,
    gravity: wp.array(dtype=wp.vec3),
    step_dt: wp.array(dtype=float),
    h: float,
    lower: wp.vec3,
    upper: wp.vec3,
    face_in: wp.array(dtype=wp.int32),
    bary_in: wp.array(dtype=wp.vec3),
    x_in: wp.array(dtype=wp.vec3),
    v_in: wp.array(dtype=wp.vec3),
    phase_in: wp.array(dtype=wp.int32),
    face_out: wp.array(dtype=wp.int32),
    bary_out: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
    phase_out: wp.array(dtype=wp.int32),
    events: wp.array(dtype=wp.int32),
):
    """After the solver's step: particles on the surface that it cannot hold detach (the force
    balance of the module's docstring), particles in flight move ballistically from ``*_in`` and
    land or leave; ``events`` counts detached, landed and lost particles ([0], [1], [2])."""
    i = wp.tid()
    phase = phase_in[i]
    g = gravity[0]
    dt = step_dt[0]
    # phases from LOST on (the film's SETTLED, flowtex/film.py) no longer move
    if phase >= LOST or (phase == IN_FLIGHT and dt == 0.0):
        face_out[i] = face_in[i]
        bary_out[i] = bary_in[i]
        x_out[i] = x_in[i]
        v_out[i] = v_in[i]
        phase_out[i] = phase
        return
    if phase == IN_FLIGHT:
        v = v_in[i] + dt * g
        start = x_in[i]
        path = v * dt
        length = wp.length(path)
        face_out[i] = face_in[i]
        bary_out[i] = bary_in[i]
        x_out[i] = start + path
        v_out[i] = v
        phase_out[i] = IN_FLIGHT
        if length > 0.0:
            direction = path / length
            offset = RAY_START_OFFSET * h
            hit = wp.mesh_query_ray(mesh, start + offset * direction, direction, wp.max(length - offset, 0.0))
            if hit.result:
                n = surface.face_normal[hit.face]
                if wp.dot(direction, n) < 0.0:
                    point = start + (offset + hit.t) * direction
                    corners = surface.faces[hit.face]
                    grad = surface.face_bary_grad[hit.face]
                    local = point - surface.points[corners[0]]
                    bary = wp.vec3(1.0, 0.0, 0.0) + wp.vec3(wp.dot(grad[0], local), wp.dot(grad[1], local),
                                                            wp.dot(grad[2], local))
                    bary = wp.vec3(wp.max(bary[0], 0.0), wp.max(bary[1], 0.0), wp.max(bary[2], 0.0))
                    bary = bary / (bary[0] + bary[1] + bary[2])
                    face_out[i] = hit.face
                    bary_out[i] = bary
                    x_out[i] = point_on_face(surface.points, corners, bary)
                    # tangent to the smooth surface there, as the walk keeps every velocity
                    n_smooth = smooth_normal(surface.face_corner_normal, hit.face, bary)
                    v_out[i] = v - wp.dot(v, n_smooth) * n_smooth
                    phase_out[i] = ON_SURFACE
                    wp.atomic_add(events, 1, 1)
                    return
                phase_out[i] = LOST
                x_out[i] = start
                v_out[i] = wp.vec3(0.0)
                wp.atomic_add(events, 2, 1)
                return
        x = x_out[i]
        if x[0] < lower[0] or x[1] < lower[1] or x[2] < lower[2] or x[0] > upper[0] or x[1] > upper[1] \
                or x[2] > upper[2]:
            phase_out[i] = LOST
            v_out[i] = wp.vec3(0.0)
            wp.atomic_add(events, 2, 1)
        return
    # on the surface: the solver has moved it; can the surface hold it where it ended up?
    phase_out[i] = ON_SURFACE
    face = face_out[i]
    bary = bary_out[i]
    n = smooth_normal(surface.face_corner_normal, face, bary)
    v = v_out[i]
    speed = wp.length(v)
    kappa = float(0.0)
    if speed > 0.0:
        direction = v / speed
        kappa = wp.max(smooth_curvature(surface, face, bary, direction), 0.0)
        if face != face_in[i]:
            # a crease the step went over: the turn of the smooth normal beyond the smooth part
            before = smooth_normal(surface.face_corner_normal, face_in[i], bary_in[i])
            turn = wp.acos(wp.clamp(wp.dot(before, n), -1.0, 1.0))
            if wp.dot(n - before, direction) > 0.0:
                travelled = wp.length(x_out[i] - x_in[i])
                kappa = wp.max(kappa, wp.max(turn - kappa * travelled, 0.0) / h)
    needed = wp.dot(g, n) + speed * speed * kappa
    hold = fluid_adhesion[particle_fluid[i]]
    if not wp.isinf(hold):  # a fluid with no adhesion clings on any substrate
        hold = hold * wettability_at(wettability, face, bary)
    if needed > hold:
        # it leaves with the velocity it had before the step turned it over a crease
        phase_out[i] = IN_FLIGHT
        v_out[i] = v_in[i]
        wp.atomic_add(events, 0, 1)


def has_convex_crease(surface: Surface) -> bool:
    """Whether two faces meet at a convex edge sharper than SMOOTHING_ANGLE_DEGREES, where the
    corner normals split (surface.py) and a film turning over it needs |v|^2 angle / h."""
    adjacent = surface.face_adjacent.numpy()
    normal = surface.host_face_normal.astype(np.float64)
    centroid = surface.host_points[surface.host_faces].mean(axis=1)
    face, corner = np.nonzero(adjacent >= 0)
    other = adjacent[face, corner]
    sharp = np.einsum("nd,nd->n", normal[face], normal[other]) < math.cos(math.radians(SMOOTHING_ANGLE_DEGREES))
    convex = np.einsum("nd,nd->n", centroid[other] - centroid[face], normal[face]) < 0.0
    return bool(np.any(sharp & convex))


class Drips:
    """The drip pass: detaching, flying and landing particles; see the module's docstring.

    Built by :meth:`build` only for a scene where some face can drip; ``events`` counts detached,
    landed and lost particles over the run, on the device.
    """

    def __init__(self, surface: Surface, particles: ParticleModel, adhesion: np.ndarray, wettability: UvMap):
        device = surface.device
        self.surface = surface
        self.particles = particles
        self.mesh = wp.Mesh(points=surface.points, indices=wp.array(surface.host_faces.astype(np.int32).ravel(),
                                                                     dtype=wp.int32, device=device))
        self.fluid_adhesion = wp.array(adhesion, dtype=wp.float32, device=device)
        self.wettability = wettability
        lower, upper = surface.bounds
        margin = 0.5 * float(np.linalg.norm(upper - lower))
        self.lower, self.upper = wp.vec3(*(lower - margin)), wp.vec3(*(upper + margin))
        self.events = wp.zeros(3, dtype=wp.int32, device=device)

    @staticmethod
    def build(surface: Surface, particles: ParticleModel, scene: Scene) -> Drips | None:
        """The pass, or None when nothing can drip: no fluid has an adhesion, or there is no
        convex crease for a fast film to fly off and, with a fixed model, no walkable face whose normal has gravity's pull away from it
        above every fluid's adhesion (times the lowest wettability), or, with a turning model,
        gravity no stronger than every fluid's adhesion (times the lowest wettability)."""
        mpu = particles.meters_per_simulation_unit
        # a fluid with no adhesion given clings always
        adhesion = np.array([math.inf if fluid.adhesion is None else fluid.adhesion for fluid in scene.fluids],
                            dtype=np.float64) / mpu
        if np.all(np.isinf(adhesion)):
            return None
        gravity = np.asarray(scene.gravity, dtype=np.float64) / mpu
        if scene.rotation is not None:
            pull = float(np.linalg.norm(gravity))
        else:
            pull = float((surface.host_face_normal[surface.walkable_faces] @ gravity).max(initial=-math.inf))
        wettability, lowest = wettability_map(surface, scene)
        if pull <= adhesion.min() * lowest and not has_convex_crease(surface):
            return None
        return Drips(surface, particles, adhesion, wettability)

    def attach(self, *states: State) -> None:
        """Gives each state its particles' phases, all on the surface."""
        for state in states:
            state.particle_airborne = wp.zeros(state.particle_count, dtype=wp.int32, device=self.surface.device)

    def step(self, state_in: State, state_out: State, control: Control) -> None:
        """Detaches, flies and lands the particles of ``state_out`` (which the solver has just
        stepped from ``state_in``); only launches, so it can be captured."""
        wp.launch(move_drips, dim=self.particles.particle_count,
                  inputs=[self.surface.arrays, self.mesh.id, self.particles.particle_fluid, self.fluid_adhesion,
                          self.wettability, control.gravity, control.dt, self.particles.smoothing_length, self.lower, self.upper,
                          state_in.particle_face, state_in.particle_bary, state_in.particle_x, state_in.particle_v,
                          state_in.particle_airborne],
                  outputs=[state_out.particle_face, state_out.particle_bary, state_out.particle_x,
                           state_out.particle_v, state_out.particle_airborne, self.events],
                  device=self.surface.device)

    def counts(self, state: State) -> dict[str, int]:
        """Detached, landed and lost particles over the run, and those in flight in ``state``."""
        detached, landed, lost = (int(n) for n in self.events.numpy())
        in_flight = int(np.count_nonzero(state.particle_airborne.numpy() == IN_FLIGHT))
        return {"detached": detached, "landed": landed, "lost": lost, "in_flight": in_flight}
