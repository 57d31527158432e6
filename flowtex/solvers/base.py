"""What :class:`~flowtex.simulation.Simulation` needs from a solver, written down once.

Both solvers (:class:`~flowtex.solvers.neighbor.SolverNeighbor`, the exact pairwise sums, and
:class:`~flowtex.solvers.field.SolverField`, the paper's field maps) satisfy this Protocol; a new
solver that does can be stepped, planned, checkpointed and reported on without touching the
simulation. It is a typing contract only: nothing subclasses it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import warp as wp

from flowtex.state import Control, State


class SurfaceForce(Protocol):
    """A force of its own (tension, adhesion, ...) that a solver adds after its pressure and viscosity.

    Attributes:
        name: The pass's name in the solver's ``passes`` (it runs just before "integrate").

    A force that bounds the explicit step also has ``time_step_limits() -> dict[str, float]``,
    each named limit [s] (e.g. flowtex.tension's capillary waves), which the step planner keeps
    beside its own (flowtex.simulation).
    """

    name: str

    def add(self, solver: Solver, state: State, particle_accel: wp.array, control: Control) -> None:
        """Adds this force's acceleration of every particle of ``state`` to ``particle_accel``
        [simulation units / s^2, in the particle's tangent plane]. ``solver`` has evaluated the
        density of ``state`` (``state.particle_rho``) and its own forces; its neighbour lists or
        sorted cells are current. Launches only, so the step stays capturable."""
        ...


class Solver(Protocol):
    """A surface SPH solver over one static surface and one set of particles.

    Attributes:
        passes: The passes one step launches, in order, each named once (the report lists them);
            a pass the scene does not need is neither listed nor run. The last is "integrate".
        particle_accel: The non-gravity acceleration of each particle in the last step, shape
            (N,), wp.vec3 [simulation units / s^2], in the particle's tangent plane: the time step
            planner reads its largest magnitude.
        surface_forces: The :class:`SurfaceForce` passes the scene uses, in order (none: no pass).
        viscous_rate: Shape (1,), float [1/s]: the largest sum of one particle's laminar viscous
            pair weights in the last step (0 before any, and for inviscid fluids); the planner
            keeps dt times it at most CFL_VISCOUS_RATE (flowtex.simulation).
    """

    passes: list[str]
    surface_forces: list[SurfaceForce]
    particle_accel: wp.array
    viscous_rate: wp.array

    def step(self, state_in: State, state_out: State, control: Control) -> None:
        """Advances ``state_in`` by ``control.dt`` seconds into ``state_out``.

        The contract: ``state_in``'s positions and velocities are only read (its ``particle_rho``
        receives the density of the start of the step), ``state_out`` is wholly written, the
        two are never the same object, and gravity and dt are read from ``control``'s device
        arrays. With ``control.dt`` zero the step evaluates the forces of ``state_in`` and moves
        nothing. On a GPU it must only launch kernels (no host reads), so the simulation can
        capture it in a CUDA graph; host work that falls due goes to :meth:`replayed`.
        """
        ...

    def replayed(self, steps: int, state: State) -> bool:
        """Host work owed after ``steps`` captured steps replayed, ending in ``state``. Returns
        whether a buffer the captured graphs read has moved (the simulation then captures
        again)."""
        ...

    def diagnostics(self) -> dict:
        """What the report says about the solver (JSON-ready)."""
        ...

    def checkpoint_arrays(self) -> dict[str, wp.array]:
        """The solver's own arrays that carry over from step to step, for a checkpoint."""
        ...

    def restore_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Loads arrays saved from :meth:`checkpoint_arrays` (same names)."""
        ...
