"""Adhesion in the surface's plane: drops that stay put until the slope is steep enough, and wettability that steers them.

**Retention.** A drop on a tilted plate is held by its contact line: at its back the contact
angle falls to the receding angle theta_R, at its front it rises to the advancing angle
theta_A, and the surface tension gamma pulling along the line leaves a net force up the slope

    F_r = k gamma D (cos theta_R - cos theta_A)

(Furmidge, "Studies at phase interfaces I", J. Colloid Sci. 17, 1962; D the drop's width
across the slope, k a shape factor that ElSherbini & Jacobi, "Retention forces and contact
angles for critical liquid drops on non-horizontal surfaces", J. Colloid Interface Sci. 299,
2006, measured near 48/pi^3 for real drops). The drop stays while m g sin(alpha) <= F_r. The
fluid's ``adhesion`` a_adh [m/s^2] is this retention per unit mass, F_r / m, the same number
that holds its film against gravity's pull off an underside (:mod:`flowtex.drips`): the
largest acceleration the attachment to the substrate supplies. The wettability w in [0, 1] of
the substrate under the particle (the scene's map, 1 without one) scales it, so the
retention is a_hold = w a_adh, and a drop with no other force slides once

    sin(alpha_c) = w a_adh / g,

alpha_c the critical tilt from horizontal; where w a_adh >= g a drop holds even on a vertical
wall. Above it, a sliding drop with no drag or viscosity accelerates at g sin(alpha) - w a_adh
(the retention stays while it runs: the receding and advancing angles of a moving line keep
their hysteresis, Furmidge 1962). Per particle: at rest the retention is whatever cancels the
in-plane drive (gravity's tangential part plus the pressure, viscosity, wall and other forces
of the step) while that is at most a_hold; once moving it is a_hold against the motion
(Coulomb's law of friction, static and kinetic alike, the form Furmidge's balance takes).
a_adh is taken per unit mass at the size the scene resolves, a particle (Furmidge's F_r / m
falls as a drop grows, F_r growing with D and m with D^2): larger drops of one fluid are not
more easily shed than smaller ones here.

**Wettability gradient.** Where the substrate's wettability varies under a drop its two ends
pull unequally: the contact line's unbalanced Young force is gamma D (cos theta_e(front) -
cos theta_e(back)), towards the more wettable side (Greenspan, "On the motion of a small
viscous droplet that wets a surface", J. Fluid Mech. 84, 1978; Brochard, "Motions of droplets
on solid surfaces induced by chemical or thermal gradients", Langmuir 5, 1989; Chaudhury &
Whitesides, "How to make water run uphill", Science 256, 1992). It has the form of Furmidge's
retention with the two ends' wettability in place of the two hysteresis angles, so with the
map on the adhesion's scale (w from 0 to 1 spans it) a particle of extent h (the smoothing
length) is driven by

    a_w = a_adh sum_k e_k [w(x + h/2 e_k) - w(x - h/2 e_k)],

e_1, e_2 orthonormal in the face's plane: the difference of w across the particle along each
direction, a_adh h grad(w) on a smooth map. It is at most a_adh |dw| however sharp the map's
edge, so the image's resolution does not change the force. A film running onto a less
wettable region is held at its edge while the drive is at most a_adh (w_wet + w_wet - w_dry),
the retention and the contrast together (a contact line pins at a chemical step: Oliver, Huh
& Mason, "Resistance to spreading of liquids by sharp edges", J. Colloid Interface Sci. 59,
1977, and Gibbs' inequality), and on the less wettable side it is held less and runs off.

**The explicit step.** The integrator (flowtex.solvers.integrate) takes v' = v + dt (a + g),
in the smooth surface's tangent plane, then the drag. This pass runs last of the solver's
forces and picks the retention a_r, |a_r| <= a_hold, that brings the predicted velocity
v* = v + dt (a + a_w + g)_t nearest zero (Moreau, "Unilateral contact and dry friction in
finite freedom dynamics", 1988: dry friction as a projection in each step): a_r = -v* / dt
where |v*| <= dt a_hold (stuck: the drive is cancelled to round-off, and a resting particle
stays at rest), else a_r = -a_hold v* / |v*| (sliding: it removes dt a_hold of speed, less than
|v*|, so it never turns the velocity back). A step of no length (the simulation's first
evaluation) gives the static force of a resting particle, -a_t clipped to a_hold, or the
kinetic one of a moving particle.

A particle in flight (flowtex.drips) is stepped by the drip pass, which overwrites what the
solver made of it; a fluid without an adhesion, or of adhesion 0, is left alone. The pass is
built only where some fluid's adhesion is above zero (:meth:`Adhesion.build`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from flowtex.particles import ParticleModel
from flowtex.scene import Scene
from flowtex.solvers.walk import smooth_normal
from flowtex.state import Control, State
from flowtex.surface import Surface, SurfaceArrays
from flowtex.uv_maps import device_map, FULLY_WETTABLE, map_bilinear, tile_images, UvMap


@wp.func
def wettability_at(wettability: UvMap, face: int, bary: wp.vec3):
    """w at barycentrics ``bary`` of ``face``, bilinear in its tile's image; 1 without one."""
    return map_bilinear(wettability, face, bary)


@wp.func
def wettability_difference(surface: SurfaceArrays, wettability: UvMap, face: int, bary: wp.vec3, h: float):
    """sum_k e_k [w(x + h/2 e_k) - w(x - h/2 e_k)] over an orthonormal pair e_k in the face's
    plane: the offsets move the barycentrics by face_bary_grad e_k, in the face's own UV chart."""
    corners = surface.faces[face]
    e1 = wp.normalize(surface.points[corners[1]] - surface.points[corners[0]])
    e2 = wp.cross(surface.face_normal[face], e1)
    grad = surface.face_bary_grad[face]
    difference = wp.vec3(0.0)
    for k in range(2):
        e = e1
        if k == 1:
            e = e2
        step = 0.5 * h * (grad * e)
        ahead = map_bilinear(wettability, face, bary + step)
        behind = map_bilinear(wettability, face, bary - step)
        difference += (ahead - behind) * e
    return difference


@wp.kernel
def add_adhesion(
    surface: SurfaceArrays,
    wettability: UvMap,
    particle_fluid: wp.array(dtype=wp.int32),
    fluid_adhesion: wp.array(dtype=float),
    h: float,
    gravity: wp.array(dtype=wp.vec3),
    step_dt: wp.array(dtype=float),
    particle_face: wp.array(dtype=wp.int32),
    particle_bary: wp.array(dtype=wp.vec3),
    particle_v: wp.array(dtype=wp.vec3),
    particle_accel: wp.array(dtype=wp.vec3),
):
    """Adds the wettability drive and the retention of the module's docstring to ``particle_accel``,
    which holds every other force of the step."""
    i = wp.tid()
    adhesion = fluid_adhesion[particle_fluid[i]]
    if adhesion == 0.0:
        return
    face = particle_face[i]
    bary = particle_bary[i]
    dt = step_dt[0]
    drive = wp.vec3(0.0)
    if wettability.present != 0:
        drive = adhesion * wettability_difference(surface, wettability, face, bary, h)
    hold = adhesion * wettability_at(wettability, face, bary)
    n = smooth_normal(surface.face_corner_normal, face, bary)
    total = particle_accel[i] + drive + gravity[0]
    predicted = particle_v[i] + dt * total
    predicted = predicted - wp.dot(predicted, n) * n
    speed = wp.length(predicted)
    retention = wp.vec3(0.0)
    if speed > dt * hold:
        retention = -hold / speed * predicted
    elif dt > 0.0:
        retention = -predicted / dt
    else:
        # a resting particle in a step of no length: the static force
        tangential = total - wp.dot(total, n) * n
        magnitude = wp.length(tangential)
        if magnitude > 0.0:
            retention = -wp.min(1.0, hold / magnitude) * tangential
    particle_accel[i] = particle_accel[i] + drive + retention


def wettability_map(surface: Surface, scene: Scene) -> tuple[UvMap, float]:
    """The scene's wettability on the device (grey levels in the bake UVs, one image a UDIM tile,
    or none: w = 1 everywhere), and its lowest value on the bake's tiles (1 without a map, and
    on a tile without an image)."""
    if scene.wettability is None:
        return device_map(None, surface, FULLY_WETTABLE), FULLY_WETTABLE
    images = tile_images(scene.wettability, surface.udim)
    lowest = min(FULLY_WETTABLE if image is None else float(image.min()) for image in images)
    return device_map(images, surface, FULLY_WETTABLE), lowest


def fluid_adhesions(scene: Scene, mpu: float) -> np.ndarray:
    """Each fluid's adhesion in simulation units [units/s^2], float64; NaN where none is given."""
    return np.array([math.nan if fluid.adhesion is None else fluid.adhesion for fluid in scene.fluids]) / mpu


@dataclass(eq=False)
class Adhesion:
    """The in-plane adhesion pass, a :class:`~flowtex.solvers.base.SurfaceForce`; see the module's docstring.

    Attributes:
        surface, particles: The surface and the particles' constants.
        wettability: The scene's wettability map on the device.
        fluid_adhesion: a_adh per fluid, shape (F,), float32 [simulation units/s^2]; 0 where
            the fluid has none.
    """

    surface: Surface
    particles: ParticleModel
    wettability: UvMap
    fluid_adhesion: wp.array
    name: str = "adhesion"

    @staticmethod
    def build(surface: Surface, particles: ParticleModel, scene: Scene) -> Adhesion | None:
        """The pass, or None when no fluid has an adhesion above zero (a wettability map then
        steers nothing, which :meth:`flowtex.scene.Scene.validate` refuses)."""
        adhesion = np.nan_to_num(fluid_adhesions(scene, particles.meters_per_simulation_unit), nan=0.0)
        if not np.any(adhesion > 0.0):
            return None
        wettability, _ = wettability_map(surface, scene)
        return Adhesion(surface, particles, wettability,
                        wp.array(adhesion, dtype=wp.float32, device=surface.device))

    def add(self, solver, state: State, particle_accel: wp.array, control: Control) -> None:
        """Adds the adhesion of every particle of ``state``; launches only."""
        wp.launch(add_adhesion, dim=self.particles.particle_count,
                  inputs=[self.surface.arrays, self.wettability, self.particles.particle_fluid, self.fluid_adhesion,
                          self.particles.smoothing_length, control.gravity, control.dt, state.particle_face,
                          state.particle_bary, state.particle_v],
                  outputs=[particle_accel], device=self.surface.device)
