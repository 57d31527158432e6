"""Driving a solver over frames: adaptive substeps, the turning model, and health checks."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from flowtex.adhesion import Adhesion
from flowtex.drips import Drips
from flowtex.errors import FlowtexError
from flowtex.film import Film
from flowtex.indicators import MotionBounds
from flowtex.obstacles import Obstacles
from flowtex.particles import ParticleModel
from flowtex.scene import Rotation, Scene
from flowtex.solvers.base import Solver, SurfaceForce
from flowtex.solvers.neighbor import SolverNeighbor
from flowtex.state import Control, State
from flowtex.surface import Surface
from flowtex.tension import SurfaceTension
from flowtex.walls import Walls

# Courant numbers of the explicit scheme: sound and particle speed, viscous diffusion, force.
# The viscous one: an explicit step of v' = -lambda v is stable for dt lambda < 2. Once a step
# has run, the solver's viscous rate D (the largest sum of a particle's viscous pair weights)
# bounds lambda by 2 D (Gershgorin), and dt D <= CFL_VISCOUS_RATE keeps dt lambda <= 1.7 on any
# arrangement (Morris's viscosity, Wendland's W'/r over kappa: lambda = 24 nu / h^2 on a square
# lattice at h = 2 spacings, 29 on Poisson-disk samples, 70-85 where pairs come within a third of
# a spacing). Before the first step the Poisson-disk value plans it: 2 * 0.85 / 29 = 0.059 h^2 / nu.
CFL_SOUND = 0.4
CFL_VISCOSITY = 0.059
CFL_VISCOUS_RATE = 0.85
CFL_FORCE = 0.25
# How much the Courant number may grow from acceleration before the step is planned anew.
SPEEDUP_PER_PLAN = 0.1
# estimate_seconds times at least CALIBRATION_MIN_STEPS steps and goes on for CALIBRATION_SECONDS [s],
# up to CALIBRATION_MAX_STEPS
CALIBRATION_MIN_STEPS = 2
CALIBRATION_SECONDS = 0.1
CALIBRATION_MAX_STEPS = 200


@dataclass
class StepStatistics:
    """Time steps taken and what limited them; kept for the report."""

    steps: int = 0
    dt_min: float = math.inf
    dt_max: float = 0.0
    substeps_per_frame: list[int] = field(default_factory=list)
    limited_by: dict[str, int] = field(default_factory=lambda: {"sound": 0, "speed": 0, "viscosity": 0, "force": 0})
    cfl_max: float = 0.0
    density_error_mean: float = 0.0
    density_error_max: float = 0.0
    lost_particles: int = 0

    def as_dict(self) -> dict:
        substeps = np.array(self.substeps_per_frame or [0])
        return {
            "steps": self.steps,
            "dt_min": self.dt_min if self.steps else None,
            "dt_max": self.dt_max if self.steps else None,
            "substeps_per_frame": {"min": int(substeps.min()), "max": int(substeps.max()),
                                   "mean": float(substeps.mean())},
            "limited_by": self.limited_by,
        }


@wp.kernel
def turn_gravity(
    gravity_world: wp.vec3,
    axis: wp.vec3,
    radians_per_second: float,
    start: wp.float64,
    time: wp.array(dtype=wp.float64),
    dt: wp.array(dtype=float),
    gravity: wp.array(dtype=wp.vec3),
):
    """Gravity in the model's frame at ``time[0]`` (see :func:`gravity_in_model`), then the clock
    moves on by one step: the turning model's control, computed on the device."""
    turned = wp.float64(0.0)
    if time[0] > start:
        turned = time[0] - start
    angle = radians_per_second * float(turned)
    gravity[0] = wp.quat_rotate_inv(wp.quat_from_axis_angle(wp.normalize(axis), angle), gravity_world)
    time[0] = time[0] + wp.float64(dt[0])


@wp.kernel
def eval_peak_speed_accel(
    particle_v: wp.array(dtype=wp.vec3),
    particle_accel: wp.array(dtype=wp.vec3),
    peak_sq: wp.array(dtype=float),
):
    """Largest squared speed and squared acceleration over the particles, into ``peak_sq[0]``
    and ``peak_sq[1]`` (zeroed before): the step planner reads two numbers, not two arrays."""
    i = wp.tid()
    wp.atomic_max(peak_sq, 0, wp.dot(particle_v[i], particle_v[i]))
    wp.atomic_max(peak_sq, 1, wp.dot(particle_accel[i], particle_accel[i]))


def gravity_in_model(gravity_world, rotation: Rotation, time: float) -> np.ndarray:
    """Gravity seen from the model's own frame at ``time``, as the model turns in the world
    (what :func:`turn_gravity` computes each step, here on the host's device)."""
    control = Control.create(gravity_world, "cpu")
    control.time.fill_(time)
    _launch_turn_gravity(gravity_world, rotation, control, "cpu")
    return control.gravity.numpy()[0]


def _launch_turn_gravity(gravity_world, rotation: Rotation, control: Control, device) -> None:
    wp.launch(turn_gravity, dim=1,
              inputs=[wp.vec3(*np.asarray(gravity_world, dtype=np.float64)),
                      wp.vec3(*np.asarray(rotation.axis, dtype=np.float64)),
                      math.radians(rotation.degrees_per_second), rotation.start, control.time, control.dt],
              outputs=[control.gravity], device=device)


class Simulation:
    """Advances the particles frame by frame with as many substeps as stability needs.

    Args:
        surface, particles, state: The surface, the particles' constants and their start.
        scene: Gravity, rotation, obstacles, frame rate and the substep cap.
    """

    def __init__(self, surface: Surface, particles: ParticleModel, state: State, scene: Scene):
        self.surface = surface
        self.particles = particles
        self.scene = scene
        self.obstacles = Obstacles.build(surface, scene.obstacles) if scene.obstacles else None
        self.solver = _make_solver(surface, particles, scene, self.obstacles)
        self.drips = Drips.build(surface, particles, scene)
        if self.drips is not None:
            self.drips.attach(state)
        self.film = Film.build(surface, particles, scene)
        if self.film is not None:
            self.film.attach(state)
        self.state = state
        self.next_state = state.clone()
        if self.film is not None:
            self.film.share(self.state, self.next_state)
        self.time = 0.0
        self.frame_dt = 1.0 / scene.fps
        self.gravity_world = np.asarray(scene.gravity, dtype=np.float64) / particles.meters_per_simulation_unit
        self.control = Control.create(self.gravity_world, surface.device)
        self.stats = StepStatistics()
        self._peak_sq = wp.zeros(2, dtype=float, device=surface.device)
        self._peaks: tuple[float, float] | None = None
        # a step of zero length evaluates the starting state's forces, which the first frame's
        # time step must respect (particles started on top of each other push hard)
        self.solver.step(self.state, self.next_state, self.control)
        self.bounds = MotionBounds(particles, state.particle_x.numpy(), state.particle_rho.numpy(),
                                   self.gravity_at(0.0), state.particle_v.numpy())
        # on a GPU each step runs as a CUDA graph, one per direction between the two states
        self.capture = surface.device.is_cuda and wp.is_mempool_enabled(surface.device)
        self._graphs: dict[int, wp.Graph] = {}
        self.passes = list(self.solver.passes)
        if self.obstacles is not None:
            self.passes.insert(self.passes.index("integrate") + 1, "obstacles")
        if self.drips is not None:
            self.passes.append("drips")
        if self.film is not None:
            self.passes.append("film")
        if scene.rotation is not None:
            self.passes.append("rotation")

    def checkpoint(self) -> dict[str, np.ndarray]:
        """Everything the next frames depend on, as host arrays: restoring it continues the run
        bit for bit."""
        arrays = {f"state.{i}": a.numpy() for i, a in enumerate(self.state.arrays())}
        arrays.update({f"solver.{name}": a.numpy() for name, a in self.solver.checkpoint_arrays().items()})
        if self.drips is not None:
            arrays["drips.events"] = self.drips.events.numpy()
        arrays["time"] = np.array(self.time)
        arrays["stats"] = np.array(json.dumps(dataclasses.asdict(self.stats)))
        arrays.update({f"bounds.{name}": value for name, value in self.bounds.checkpoint().items()})
        return arrays

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        for i, a in enumerate(self.state.arrays()):
            a.assign(arrays[f"state.{i}"])
        self.solver.restore_arrays({name[len("solver."):]: value for name, value in arrays.items()
                                    if name.startswith("solver.")})
        if self.drips is not None:
            self.drips.events.assign(arrays["drips.events"])
        self.time = float(arrays["time"])
        self.stats = StepStatistics(**json.loads(str(arrays["stats"])))
        self.bounds.restore({name[len("bounds."):]: value for name, value in arrays.items()
                             if name.startswith("bounds.")})
        self._peaks = None

    def gravity_at(self, time: float) -> np.ndarray:
        """Gravity in the model's frame at ``time`` [simulation units/s^2]."""
        if self.scene.rotation is None:
            return self.gravity_world
        return gravity_in_model(self.gravity_world, self.scene.rotation, time)

    def stable_dt(self) -> tuple[float, str]:
        """The largest stable step for the current state (times the scene's time_step_factor),
        and which limit sets it."""
        self._peaks = None
        dt, limit, _ = self._plan_step()
        return dt, limit

    def _plan_step(self) -> tuple[float, str, float]:
        """The largest stable step, the limit that sets it, and the largest acceleration."""
        p = self.particles
        h = p.smoothing_length
        speed, accel_max = self._peak_speed_accel()
        accel_max += float(np.linalg.norm(self.gravity_world))
        # the Courant limit is the sound's while the fluid is slower than sound, else the flow's
        limits = {"sound" if speed <= p.sound_speed_max else "speed": CFL_SOUND * h / (p.sound_speed_max + speed)}
        if p.viscosity_max > 0.0:
            rate = float(self.solver.viscous_rate.numpy()[0])
            limits["viscosity"] = CFL_VISCOUS_RATE / rate if rate > 0.0 else CFL_VISCOSITY * h * h / p.viscosity_max
        if accel_max > 0.0:
            limits["force"] = CFL_FORCE * math.sqrt(h / accel_max)
        for force in self.solver.surface_forces:
            # a force may bring limits of its own (the capillary waves of surface tension)
            limits.update(getattr(force, "time_step_limits", dict)())
        name = min(limits, key=limits.get)
        return limits[name] * self.scene.time_step_factor, name, accel_max

    def _peak_speed_accel(self) -> tuple[float, float]:
        """The fastest particle's speed and the largest solver acceleration of the current state,
        reduced on the device once per state: the planner and the statistics share them."""
        if self._peaks is None:
            self._peak_sq.zero_()
            wp.launch(eval_peak_speed_accel, dim=self.particles.particle_count,
                      inputs=[self.state.particle_v, self.solver.particle_accel], outputs=[self._peak_sq],
                      device=self.surface.device)
            speed_sq, accel_sq = self._peak_sq.numpy()
            self._peaks = (math.sqrt(float(speed_sq)), math.sqrt(float(accel_sq)))
        return self._peaks

    def advance_frame(self, frame: int) -> None:
        """Simulates one frame's time.

        Raises:
            FlowtexError: The frame would need more substeps than ``max_substeps``, or the state
                became non-finite.
        """
        remaining = self.frame_dt
        substeps = 0
        # the state may have been changed between frames (a validation case holds its walls)
        self._peaks = None
        h = self.particles.smoothing_length
        while remaining > 0.0:
            dt_stable, limit, accel_max = self._plan_step()
            needed = max(1, math.ceil(remaining / dt_stable - 1e-9))
            if substeps + needed > self.scene.max_substeps:
                raise FlowtexError(_too_many_substeps(frame, substeps + needed, self.scene.max_substeps, limit))
            dt = remaining / needed
            # planned again once the fastest acceleration could have raised the Courant number
            # by SPEEDUP_PER_PLAN, so fluid that speeds up within a frame does not outrun its step
            batch = min(needed, max(1, math.floor(SPEEDUP_PER_PLAN * h / max(accel_max * dt * dt, 1e-300))))
            self.run_steps(batch, dt)
            substeps += batch
            remaining = 0.0 if batch == needed else remaining - batch * dt
            self._record_steps(dt, batch, limit)
        self._record(frame, substeps)

    def run_steps(self, steps: int, dt: float) -> None:
        """Runs ``steps`` steps of ``dt`` seconds, with no planning or checks between them: the
        inner loop of :meth:`advance_frame`, and what benchmarks time. On a GPU each step is a
        CUDA graph replay, captured the first time."""
        self.control.dt.fill_(dt)
        self.control.time.fill_(self.time)
        for _ in range(steps):
            if self.capture:
                key = id(self.state)
                if key not in self._graphs:
                    with wp.ScopedCapture(device=self.surface.device) as capture:
                        self._step()
                    self._graphs[key] = capture.graph
                wp.capture_launch(self._graphs[key])
            else:
                self._step()
            self.state, self.next_state = self.next_state, self.state
        self._peaks = None
        if self.capture and self.solver.replayed(steps, self.state):
            self._graphs.clear()
        self.time += steps * dt

    def estimate_seconds(self, frames: int) -> tuple[float, int]:
        """How long simulating ``frames`` more frames will take on this device, from a short
        calibration: a few steps at the current stable time step, timed and then undone (the
        simulation is restored bit for bit, so a bake's images do not change).

        It is a lower bound, as ``flowtex bench``'s is: fluid that speeds up takes more steps a
        frame, and on a CPU the bake's own threads share the cores.

        Returns:
            The estimate [s], and the number of steps timed.
        """
        # copies: on the CPU a checkpoint's arrays are views of the simulation's own
        saved = {name: np.array(array) for name, array in self.checkpoint().items()}
        dt, _ = self.stable_dt()
        # compiles the kernels and, on a GPU, captures the step's graph
        self.run_steps(1, dt)
        wp.synchronize_device(self.surface.device)
        steps, start = 0, time.perf_counter()
        while steps < CALIBRATION_MIN_STEPS or (time.perf_counter() - start < CALIBRATION_SECONDS
                                                and steps < CALIBRATION_MAX_STEPS):
            self.run_steps(1, dt)
            wp.synchronize_device(self.surface.device)
            steps += 1
        step_s = (time.perf_counter() - start) / steps
        self.restore(saved)
        return frames * math.ceil(self.frame_dt / dt - 1e-9) * step_s, steps

    def _step(self) -> None:
        """One step from ``state`` into ``next_state``: only launches, so it can be captured."""
        if self.scene.rotation is not None:
            _launch_turn_gravity(self.gravity_world, self.scene.rotation, self.control, self.surface.device)
        self.solver.step(self.state, self.next_state, self.control)
        if self.obstacles is not None:
            self.obstacles.enforce(self.state, self.next_state)
        if self.drips is not None:
            self.drips.step(self.state, self.next_state, self.control)
        if self.film is not None:
            self.film.step(self.state, self.next_state, self.control)

    def _record_steps(self, dt: float, count: int, limit: str) -> None:
        s = self.stats
        s.steps += count
        s.dt_min, s.dt_max = min(s.dt_min, dt), max(s.dt_max, dt)
        s.limited_by[limit] = s.limited_by.get(limit, 0) + count
        speed, _ = self._peak_speed_accel()
        s.cfl_max = max(s.cfl_max, (self.particles.sound_speed_max + speed) * dt / self.particles.smoothing_length)

    def _record(self, frame: int, substeps: int) -> None:
        s = self.stats
        s.substeps_per_frame.append(substeps)
        v = self.state.particle_v.numpy()
        x = self.state.particle_x.numpy()
        if not (np.isfinite(v).all() and np.isfinite(x).all()):
            raise FlowtexError(
                f"simulation became unstable at frame {frame} (non-finite velocities); "
                "lower the fluids' stiffness or gravity, or raise max_substeps"
            )
        rho = self.state.particle_rho.numpy()
        rest = self.particles.host_fluid.rest_density[self.particles.particle_fluid.numpy()]
        # compression only: below rest density is a free surface, not an error
        excess = np.maximum(rho / rest - 1.0, 0.0)
        s.density_error_mean = max(s.density_error_mean, float(excess.mean()))
        s.density_error_max = max(s.density_error_max, float(excess.max()))
        bary = self.state.particle_bary.numpy()
        face = self.state.particle_face.numpy()
        on_surface = (face >= 0) & (face < self.surface.stats.face_count) & np.all(bary >= -1e-5, axis=1) \
            & (np.abs(bary.sum(axis=1) - 1.0) < 1e-4)
        s.lost_particles = max(s.lost_particles, int((~on_surface).sum()))
        self.bounds.record(frame, x, v, rho, self.gravity_at(self.time))
        self.bounds.check_field_force(self.solver.diagnostics().get("field_vs_pairwise_force_error"))


def _surface_forces(surface: Surface, particles: ParticleModel, scene: Scene) -> list[SurfaceForce]:
    """The forces beyond pressure and viscosity that the scene uses; each builds itself or is None.
    Adhesion comes last: its retention cancels or brakes the sum of every other force."""
    forces = [SurfaceTension.build(surface, particles, scene), Adhesion.build(surface, particles, scene)]
    return [force for force in forces if force is not None]


def _make_solver(surface: Surface, particles: ParticleModel, scene: Scene, obstacles: Obstacles | None) -> Solver:
    forces = _surface_forces(surface, particles, scene)
    if scene.solver == "field":
        from flowtex.solvers.field import SolverField

        return SolverField(surface, particles, resolution=scene.field_resolution, surface_forces=forces)
    walls = None if scene.wall == "none" else Walls.build(surface, particles, scene.obstacles, obstacles, scene.wall)
    return SolverNeighbor(surface, particles, walls=walls, surface_forces=forces)


def _too_many_substeps(frame: int, substeps: int, cap: int, limit: str) -> str:
    cause = {
        "sound": "the fluids' stiffness (sound speed) is too high for this frame rate; lower stiffness",
        "speed": "the fluid runs too fast for its particle spacing; lower gravity, raise the fluids' drag, "
                 "or use fewer particles",
        "viscosity": "a fluid's viscosity is too high for this particle spacing; lower viscosity or the particle count",
        "force": "forces are too strong (gravity or pressure); lower gravity or stiffness",
        "tension": "a fluid's surface_tension is too strong for this particle spacing; lower surface_tension "
                   "or the particle count",
    }[limit]
    return f"frame {frame} needs {substeps} substeps (max_substeps is {cap}): {cause}, or raise max_substeps"
