"""How fast this machine simulates and bakes a mesh: what ``flowtex bench`` prints.

For each solver and particle count, the full step (forces, integration and surface walking) as a
bake runs it: :meth:`Simulation.run_steps`, one CUDA graph replay a step on a GPU, timed over
blocks of steps after a warm-up frame, the device synchronised around each block, the median
block kept. For each texture size, the bake of one frame: the splat alone, and the whole frame
with its images copied to the host. ``benchmarks/bench_step.py`` times issue 7's cases with the
same functions.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import warp as wp

from flowtex.budget import check_memory, resolve_device, uv_covered_fraction
from flowtex.mesh_io import MeshData
from flowtex.particles import seed_particles
from flowtex.scene import Scene
from flowtex.simulation import Simulation
from flowtex.surface import Surface
from flowtex.texels import bake_texel_uvs

# Poisson-disk placement of millions of particles takes tens of seconds; beyond this count the
# particles are placed at random, which clumps them a little and makes a step somewhat dearer.
POISSON_LIMIT = 300_000
# A timed block runs at least this long, so the host's timer and the synchronisation are noise.
BLOCK_SECONDS = 0.02
MAX_BLOCK_STEPS = 200
# Steps a warm-up runs between plans of its time step.
WARMUP_BLOCK = 10


@dataclass
class StepTiming:
    solver: str
    particles: int
    placement: str
    seed_s: float
    captured: bool
    step_ms: float
    particle_steps_per_s: float
    steps_per_frame: int


@dataclass
class FrameTiming:
    resolution: int
    particles: int
    texels: int
    splat_ms: float
    frame_ms: float


@dataclass
class BenchResult:
    device: str
    device_name: str
    mesh_faces: int
    frames: int
    steps: list[StepTiming] = field(default_factory=list)
    bakes: list[FrameTiming] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def median_ms(run: Callable[[], None], repeats: int, inner: int) -> float:
    """Median over ``repeats`` blocks of ``inner`` calls, in ms per call, the device synchronised."""
    times = []
    for _ in range(repeats):
        wp.synchronize()
        start = time.perf_counter()
        for _ in range(inner):
            run()
        wp.synchronize()
        times.append((time.perf_counter() - start) / inner * 1e3)
    return statistics.median(times)


def _steps_per_block(step_ms: float) -> int:
    return max(1, min(MAX_BLOCK_STEPS, math.ceil(BLOCK_SECONDS * 1e3 / max(step_ms, 1e-6))))


def time_step(mesh: MeshData, scene: Scene, device=None, repeats: int = 15,
              warmup_steps: int | None = None) -> StepTiming:
    """The full step of ``scene.solver`` for ``scene.particle_count`` particles on ``mesh``.

    The warm-up is two frames, or with ``warmup_steps`` that many steps, each block of
    WARMUP_BLOCK at the stable step planned before it: a viscous paint at 1M particles needs
    about 14,000 steps a frame, more than a benchmark should spend before its timed blocks."""
    device = resolve_device(device)
    with wp.ScopedDevice(device):
        surface = Surface.from_mesh(mesh, device=device)
        poisson = scene.particle_count <= POISSON_LIMIT
        start = time.perf_counter()
        particles, state = seed_particles(surface, scene, poisson=poisson)
        seed_s = time.perf_counter() - start
        simulation = Simulation(surface, particles, state, replace(scene, max_substeps=1_000_000))
        # compiles the kernels, captures the step and relaxes the placement's clumps
        if warmup_steps is None:
            simulation.advance_frame(2)
        else:
            for _ in range(math.ceil(warmup_steps / WARMUP_BLOCK)):
                simulation.run_steps(WARMUP_BLOCK, simulation.stable_dt()[0])
        dt, _ = simulation.stable_dt()
        first = median_ms(lambda: simulation.run_steps(1, dt), 3, 1)
        inner = _steps_per_block(first)
        step_ms = median_ms(lambda: simulation.run_steps(inner, dt), repeats, 1) / inner
    return StepTiming(solver=scene.solver, particles=particles.particle_count,
                      placement="poisson disk" if poisson else "random", seed_s=seed_s, captured=simulation.capture,
                      step_ms=step_ms, particle_steps_per_s=particles.particle_count / (step_ms * 1e-3),
                      steps_per_frame=math.ceil(simulation.frame_dt / dt - 1e-9))


def time_frame(mesh: MeshData, scene: Scene, device=None, repeats: int = 15) -> FrameTiming:
    """The bake of one frame of ``scene.maps`` at ``scene.resolution``, particles placed at random."""
    from flowtex.baker import Baker
    from flowtex.texels import build_bake_texel_map

    device = resolve_device(device)
    with wp.ScopedDevice(device):
        surface = Surface.from_mesh(mesh, device=device)
        particles, state = seed_particles(surface, scene, poisson=False)
        # the simulation gives the state what the scene's passes keep (the film's texels, the drips' phases)
        state = Simulation(surface, particles, state, scene).state
        texel_map = build_bake_texel_map(mesh, scene.resolution, device=device)
        baker = Baker(surface, particles, texel_map, scene, mesh)
        baker.bake(state)
        splat_ms = median_ms(lambda: baker.gather(state), repeats, 3)
        frame_ms = median_ms(lambda: baker.bake(state), max(3, repeats // 3), 1)
    return FrameTiming(resolution=scene.resolution, particles=particles.particle_count, texels=baker.texel_count,
                       splat_ms=splat_ms, frame_ms=frame_ms)


def run_bench(mesh: MeshData, scene: Scene, *, solvers=None, particle_counts=None, resolutions=None, device=None,
              repeats: int = 15, progress: Callable[[int, int], None] | None = None) -> BenchResult:
    """Times every solver at every particle count, then one frame's bake at every texture size.

    Left out, the solvers, counts and sizes are the scene's own: ``flowtex bench mesh.obj`` times
    the bake ``flowtex bake mesh.obj`` would run.

    Raises:
        FlowtexError: A setting that is not allowed, or a case that would not fit in memory.
    """
    solvers = tuple(solvers or (scene.solver,))
    particle_counts = tuple(particle_counts or (scene.particle_count,))
    resolutions = tuple(resolutions or (scene.resolution,))
    device = resolve_device(device)
    covered = uv_covered_fraction(bake_texel_uvs(mesh))
    cases = [replace(scene, solver=s, particle_count=n) for s in solvers for n in particle_counts]
    frames = [replace(scene, resolution=r, particle_count=max(particle_counts)) for r in resolutions]
    # every case is checked before the first one runs: a bad one stops the bench at once
    for case in cases + frames:
        case.validate()
        check_memory(case, len(mesh.faces), device, covered_fraction=covered, tiles=mesh.tile_count)
    name = device.name if device.is_cuda else f"{platform.machine()} CPU, {os.cpu_count()} cores, a kernel on one"
    result = BenchResult(device=device.alias, device_name=name, mesh_faces=len(mesh.faces),
                         frames=scene.frames)
    total = len(cases) + len(frames)
    for case in cases:
        result.steps.append(time_step(mesh, case, device, repeats))
        if progress:
            progress(len(result.steps), total)
    for case in frames:
        result.bakes.append(time_frame(mesh, case, device, repeats))
        if progress:
            progress(len(result.steps) + len(result.bakes), total)
    return result


def format_table(result: BenchResult) -> str:
    """The timings as Markdown tables, with what a bake of the scene's frames would spend simulating
    (frame 1 shows the start, so a bake of n frames simulates n - 1)."""
    simulated = max(result.frames - 1, 0)
    lines = [f"{result.device_name} ({result.device}), {result.mesh_faces} triangles", "",
             "| solver | particles | placement | step [ms] | particle-steps/s | CUDA graph | steps a frame "
             f"| simulating {result.frames} frames, estimated [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for s in result.steps:
        estimate = simulated * s.steps_per_frame * s.step_ms * 1e-3
        lines.append(f"| {s.solver} | {s.particles:,} | {s.placement} | {s.step_ms:.4g} | {s.particle_steps_per_s:.3g} "
                     f"| {'yes' if s.captured else 'no'} | {s.steps_per_frame} | {estimate:.3g} |")
    if result.bakes:
        lines += ["", "| texture | particles | texels covered | splat [ms] | frame, images on the host [ms] |",
                  "|---|---|---|---|---|"]
        for b in result.bakes:
            lines.append(f"| {b.resolution}² | {b.particles:,} | {b.texels:,} | {b.splat_ms:.3g} | {b.frame_ms:.3g} |")
    return "\n".join(lines)
