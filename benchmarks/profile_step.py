"""Where a step's time goes on a GPU: each kernel, memset and sort of one surface step (issue 7).

    python benchmarks/profile_step.py [--device cuda] [--counts 31000,227000,1000000] [--solver neighbor]

Runs steps uncaptured under Warp's activity timing (CUDA events per launch) and prints, per
particle count, the mean time of every launch in a step, largest first. The sum leaves out the
gaps between launches, which a captured step mostly closes.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import warp as wp


def profile(count: int, device: str, solver: str, steps: int) -> dict:
    from flowtex.particles import seed_particles
    from flowtex.primitives import uv_sphere
    from flowtex.scene import Scene
    from flowtex.simulation import Simulation
    from flowtex.surface import Surface

    surface = Surface.from_mesh(uv_sphere(segments=128, rings=64), device=device)
    scene = Scene(particle_count=count, solver=solver, max_substeps=100_000)
    particles, state = seed_particles(surface, scene, poisson=count <= 300_000)
    simulation = Simulation(surface, particles, state, scene)
    simulation.capture = False  # launch by launch, so each can be timed
    simulation.advance_frame(1)
    dt, _ = simulation.stable_dt()
    simulation.run_steps(3, dt)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    simulation.run_steps(steps, dt)
    results = wp.timing_end()
    per_launch = collections.defaultdict(float)
    for r in results:
        per_launch[r.name] += r.elapsed / steps
    rows = sorted(per_launch.items(), key=lambda item: -item[1])
    return {"particles": particles.particle_count, "solver": solver, "launches_per_step": len(results) / steps,
            "step_ms": sum(per_launch.values()), "launches": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--counts", default="31000,227000,1000000")
    parser.add_argument("--solver", default="neighbor")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    found = [profile(int(c), args.device, args.solver, args.steps) for c in args.counts.split(",")]
    if args.log:
        args.log.write_text(json.dumps(found, indent=2))
    print(f"\n{wp.get_device(args.device)}")
    for f in found:
        print(f"\n{f['solver']}, {f['particles']} particles: {f['step_ms']:.4f} ms in "
              f"{f['launches_per_step']:.0f} launches per step")
        print("| launch | ms per step | share |")
        print("|---|---|---|")
        for name, ms in f["launches"]:
            print(f"| {name[:60]} | {ms:.4f} | {ms / f['step_ms']:.0%} |")


if __name__ == "__main__":
    main()
