"""What changes during a run: particle State each step, and Control for inputs that vary in time."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp


@dataclass(eq=False)
class State:
    """Particles on the surface at one instant; every array has shape (N,).

    Lengths are in simulation units, the surface's (``flowtex.surface``): one is
    ``surface.stats.length_unit`` mesh units.

    Attributes:
        particle_face: Face each particle lies on, int32.
        particle_bary: Barycentric coordinates in that face, wp.vec3, each in [0, 1], sum 1.
        particle_x: 3D position, wp.vec3 [simulation units]; on the surface always the barycentric
            point of the face.
        particle_v: Velocity, wp.vec3 [simulation units/s], tangent to the smooth surface at the particle
            (normal to its face's corner normals interpolated, :func:`flowtex.solvers.walk.smooth_normal`).
        particle_rho: Areal density from the last density pass, float32 [kg/m^2, relative].
        particle_airborne: Each particle's phase where the scene drips (flowtex.drips): 0 on the
            surface, 1 in flight (particle_x and particle_v are then its 3D position and velocity,
            particle_face and particle_bary the place it left), 2 lost to the scene; int32. None
            in a scene that cannot drip. The film pass (flowtex.film) adds the phase SETTLED (3):
            a particle whose volume is spent or that dried, at rest where it stopped.
        particle_volume: The volume each particle still carries [m^3], float64, where the scene
            deposits, dries or soaks in (flowtex.film); its SPH mass stays its own until it settles.
        texel_film: Per texel of the bake image (row-major, V up as the images), the film pass's
            accumulators, shape (H * W, 5), float64: residue [m^3], absorbed [m^3], the time
            [s] until which the residue there is wet, the parcel whose meniscus laid it and the
            fluid that last left volume there (-1 for none; flowtex.film's columns). One array
            shared by a simulation's two states (the pass adds to it in place); a clone copies
            it, so a frame's snapshot keeps that frame's residue.
        film_clock: Simulated time [s] the film pass keeps for drying, shape (1,), float64,
            shared as ``texel_film`` is.
    """

    particle_face: wp.array
    particle_bary: wp.array
    particle_x: wp.array
    particle_v: wp.array
    particle_rho: wp.array
    particle_airborne: wp.array | None = None
    particle_volume: wp.array | None = None
    texel_film: wp.array | None = None
    film_clock: wp.array | None = None

    @property
    def particle_count(self) -> int:
        return len(self.particle_face)

    def clone(self) -> State:
        return State(**{name: wp.clone(a) for name, a in self.named_arrays()})

    def assign(self, other: State) -> None:
        """Copies ``other`` into this state's arrays (no allocation)."""
        for mine, theirs in zip(self.arrays(), other.arrays()):
            mine.assign(theirs)

    def arrays(self) -> tuple[wp.array, ...]:
        return tuple(a for _, a in self.named_arrays())

    def named_arrays(self) -> list[tuple[str, wp.array]]:
        """The arrays the state has (the optional ones where set), with their field names."""
        names = ("particle_face", "particle_bary", "particle_x", "particle_v", "particle_rho", "particle_airborne",
                 "particle_volume", "texel_film", "film_clock")
        return [(name, getattr(self, name)) for name in names if getattr(self, name) is not None]


@dataclass(eq=False)
class Control:
    """Inputs that vary during a run, kept in device arrays so a captured step sees new values.

    Attributes:
        gravity: Gravity in the model's own frame, shape (1,), wp.vec3 [simulation units/s^2].
            It turns when the model rotates in the world.
        dt: The step's length, shape (1,), float32 [s].
        time: Simulated time at the start of the step, shape (1,), float64 [s]; only the
            turning model reads it.
    """

    gravity: wp.array
    dt: wp.array
    time: wp.array

    @staticmethod
    def create(gravity, device, dt: float = 0.0) -> Control:
        """A control with ``gravity`` (a 3-vector) and step ``dt``, at time 0."""
        return Control(gravity=wp.array([gravity], dtype=wp.vec3, device=device),
                       dt=wp.array([dt], dtype=wp.float32, device=device),
                       time=wp.zeros(1, dtype=wp.float64, device=device))
