"""Indicators that catch an unstable run: the fluid's energy and its fastest particle against what
gravity and the start's compression can have given them (issue 16, deliverable 7; docs/ACCURACY.md,
"Instability indicators").

Energy. Every force of the fluid but two takes energy out of it: the substrate's drag, the laminar
and the artificial viscosity dissipate, walls and obstacles hold. Gravity does work W = Σ_i m_i
∫ g(t)·dx_i (with a turning model g turns in the model's frame, so W is the work, not a potential
difference), and pressure turns the elastic energy of compression, E = Σ_i m_i u(ρ_i) with
u(ρ) = ∫_{ρ0}^{ρ} p/ρ'^2 dρ' = k (ln(ρ/ρ0) + ρ0/ρ - 1) above rest (0 below, where p is floored
at 0), into motion and back. So from any time t0 on

    KE(t) + E(t) + dissipated = KE(t0) + E(t0) + W(t) - W(t0),     KE(t) <= KE(t0) + E(t0) + W(t) - W(t0)

and ``energy_ratio`` = KE(t) / (KE(t0) + E(t0) + W(t) - W(t0)) is at most 1 in any run whose
forces are right; a scheme that injects energy (a step too long for its forces, fields too coarse
for the kernel) takes it past 1. t0 is the end of the first frame simulated, not the start: the
discrete pressure force (the spiky gradient over its moment) is not the gradient of this E, and
from a seeded start, whose close pairs hold most of the elastic energy, it releases more than E(0)
(measured: 1.14 times E(0) + W in a frictionless 400-particle bake's first frame); after that
frame the fluid is near its rest density, where E is small and the difference with it second
order. The work is summed once a frame from the positions the frame's health check reads anyway,
with the gravity of the frame's two ends (the trapezoid rule: exact for constant gravity, off by
the square of the angle the model turns in a frame otherwise).

Speed. A particle that fell dh alone reaches sqrt(2 g dh). Here dh_max is the largest drop of any
particle so far, measured as its own gravity work over |g| (so it follows a turning gravity), and
the bound sqrt(2 g dh_max + 2 u_max + v0_max^2) adds the largest elastic energy per unit mass a
particle started with and the largest speed it started with (a fluid set moving, as the
validation's turning sphere). It is not a strict bound for one particle: pressure hands energy from particle to
particle, and frictionless fluid outruns it (the dam-break front of shallow-water theory runs at
sqrt(2) times it, the jets of impacts up to 2.4 times in the walls' frictionless columns), so a
bake warns only above SPEED_RATIO_LIMIT times it, more than frictionless flow reached in any
case measured and less than the launches by broken walls before issue 16 (5 to 64 times).

Both ratios read a fluid moving at a thousandth of its sound speed as at rest (REST_SPEED_FRACTION):
below that the ratios would compare rounding noise with nothing.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

# the energy ratio above this is energy the scheme made: the bound is 1 (exactly met by free fall),
# and the margin covers rounding (the work summed from float32 positions frame by frame) and the
# trapezoid rule's error under a turning gravity
ENERGY_RATIO_LIMIT = 1.01
# fastest speed over sqrt(2 g dh_max + 2 u_max + v0_max^2) above this warns (see the module's docstring)
SPEED_RATIO_LIMIT = 3.0
# speeds below this fraction of the fastest sound speed count as rest in both ratios
REST_SPEED_FRACTION = 1e-3
FIELD_FORCE_ERROR_LIMIT = 0.05
"""The field solver's pressure force over the exact pairwise sums (relative L2) above which a bake
warns: 2.5 times what "auto" gives at the default scene (2%, docs/FIELD_SOLVER.md, section 6)."""


def elastic_energy_per_mass(rho: np.ndarray, rest_density: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """u(ρ) = k (ln(ρ/ρ0) + ρ0/ρ - 1) above rest density, 0 below (pressure floored at 0), float64."""
    ratio = np.maximum(np.asarray(rho, np.float64) / rest_density, 1.0)
    return stiffness * (np.log(ratio) + 1.0 / ratio - 1.0)


class MotionBounds:
    """The energy balance and the speed bound of one run, updated once a frame on the host.

    Args:
        particles: The particles' constants (masses, rest densities, stiffness per fluid).
        x, rho: The start's positions (N, 3) and densities (N,) [simulation units].
        gravity: Gravity in the model's frame at the start (3,) [simulation units/s^2].
        v: The start's velocities (N, 3), None for a fluid at rest.
    """

    def __init__(self, particles, x: np.ndarray, rho: np.ndarray, gravity: np.ndarray, v: np.ndarray | None = None):
        fluid = particles.particle_fluid.numpy()
        constants = particles.host_fluid
        self.mass = constants.mass[fluid].astype(np.float64)
        self.rest_density = constants.rest_density[fluid].astype(np.float64)
        self.stiffness = constants.stiffness[fluid].astype(np.float64)
        self.elastic_per_mass_max = float(self._elastic_per_mass(rho).max(initial=0.0))
        # KE(t0) + E(t0) - W(t0), set by the first frame recorded
        self.reference_energy: float | None = None
        self.start_speed_sq_max = 0.0 if v is None else float(np.einsum("ij,ij->i", v, v, dtype=np.float64).max(initial=0.0))
        rest_speed = REST_SPEED_FRACTION * particles.sound_speed_max
        self.rest_energy = 0.5 * float(self.mass.sum()) * rest_speed**2
        self.rest_speed = rest_speed
        self.previous_x = np.asarray(x, np.float64).copy()
        self.previous_gravity = np.asarray(gravity, np.float64).copy()
        self.work = np.zeros(len(self.mass))
        self.energy_ratio = 0.0
        self.speed_ratio = 0.0
        self.energy_frame = 0
        self.speed_frame = 0
        self.warned: dict[str, str] = {}

    def _elastic_per_mass(self, rho: np.ndarray) -> np.ndarray:
        return elastic_energy_per_mass(rho, self.rest_density, self.stiffness)

    def record(self, frame: int, x: np.ndarray, v: np.ndarray, rho: np.ndarray, gravity: np.ndarray) -> None:
        """The frame's ratios from its positions (N, 3), velocities (N, 3), densities (N,) and the
        gravity at its end."""
        x = np.asarray(x, np.float64)
        gravity = np.asarray(gravity, np.float64)
        self.work += (x - self.previous_x) @ (0.5 * (gravity + self.previous_gravity))
        self.previous_x, self.previous_gravity = x, gravity
        speed_sq = np.einsum("ij,ij->i", v, v, dtype=np.float64)
        kinetic = 0.5 * float(self.mass @ speed_sq)
        work = float(self.mass @ self.work)
        if self.reference_energy is None:
            # the bound starts here (it holds trivially at its own start)
            self.reference_energy = kinetic + float(self.mass @ self._elastic_per_mass(rho)) - work
            energy_ratio = 0.0
        else:
            available = max(self.reference_energy + work, self.rest_energy)
            energy_ratio = kinetic / available if available > 0.0 else (0.0 if kinetic == 0.0 else math.inf)
        largest_work = max(float(self.work.max(initial=0.0)), 0.0)
        drop = largest_work / max(float(np.linalg.norm(gravity)), 1e-300)
        bound = math.sqrt(2.0 * (largest_work + self.elastic_per_mass_max) + self.start_speed_sq_max
                          + self.rest_speed**2)
        fastest = math.sqrt(float(speed_sq.max(initial=0.0)))
        # a fluid with no sound speed, gravity or motion (bound 0) has nothing to outrun unless it moves
        speed_ratio = fastest / bound if bound > 0.0 else (0.0 if fastest == 0.0 else math.inf)
        if energy_ratio > self.energy_ratio:
            self.energy_ratio, self.energy_frame = energy_ratio, frame
        if speed_ratio > self.speed_ratio:
            self.speed_ratio, self.speed_frame = speed_ratio, frame
        if energy_ratio > ENERGY_RATIO_LIMIT:
            self._warn("energy", f"frame {frame}: the fluid's kinetic energy is {energy_ratio:.2f} times what gravity "
                       "and compression gave it since the first frame (at most 1 in a stable run): the scheme is "
                       "adding energy; lower time_step_factor, or with the field solver raise field_resolution")
        if speed_ratio > SPEED_RATIO_LIMIT:
            self._warn("speed", f"frame {frame}: a particle runs {speed_ratio:.1f} times the speed its largest drop "
                       f"({drop:.3g} simulation units) allows (warned above {SPEED_RATIO_LIMIT:g}): lower "
                       "time_step_factor, or raise the fluids' drag or viscosity")

    def check_field_force(self, error: float | None) -> None:
        """Warns once when the field solver's forces are further than FIELD_FORCE_ERROR_LIMIT from the pairwise sums."""
        if error is not None and error > FIELD_FORCE_ERROR_LIMIT:
            self._warn("field_force", f"the field solver's pressure force is {100 * error:.1f}% off the exact pairwise "
                       f"sums (warned above {100 * FIELD_FORCE_ERROR_LIMIT:g}%): raise field_resolution (\"auto\" "
                       "sizes it) or use the neighbour solver")

    def _warn(self, bound: str, message: str) -> None:
        """One line on stderr the first time a bound breaks; the report lists it (:meth:`warnings`)."""
        if bound not in self.warned:
            self.warned[bound] = message
            print(f"warning: {message}", file=sys.stderr)

    def warnings(self) -> list[str]:
        return list(self.warned.values())

    @property
    def broken(self) -> bool:
        """Whether any bound broke so far: the report's status is then "unstable"."""
        return bool(self.warned)

    def errors(self) -> dict:
        """The report's indicators: both ratios and the frames of their maxima."""
        return {"energy_ratio": self.energy_ratio, "energy_ratio_frame": self.energy_frame,
                "speed_ratio": self.speed_ratio, "speed_ratio_frame": self.speed_frame}

    def checkpoint(self) -> dict[str, np.ndarray]:
        return {"work": self.work, "previous_x": self.previous_x, "previous_gravity": self.previous_gravity,
                "maxima": np.array([self.energy_ratio, self.energy_frame, self.speed_ratio, self.speed_frame]),
                "reference_energy": np.array(np.nan if self.reference_energy is None else self.reference_energy),
                "start_speed_sq_max": np.array(self.start_speed_sq_max),
                "warned": np.array(json.dumps(self.warned))}

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        self.work = np.array(arrays["work"], np.float64)
        self.previous_x = np.array(arrays["previous_x"], np.float64)
        self.previous_gravity = np.array(arrays["previous_gravity"], np.float64)
        energy, energy_frame, speed, speed_frame = (float(a) for a in arrays["maxima"])
        self.energy_ratio, self.energy_frame = energy, int(energy_frame)
        self.speed_ratio, self.speed_frame = speed, int(speed_frame)
        self.start_speed_sq_max = float(arrays["start_speed_sq_max"])
        reference = float(arrays["reference_energy"])
        self.reference_energy = None if math.isnan(reference) else reference
        self.warned = json.loads(str(arrays["warned"]))
