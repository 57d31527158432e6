"""The paper's Table 1: steps per second of the field solver over field resolutions and particle counts.

    python benchmarks/bench_table1.py [--device cpu|cuda] [--quick] [--budget 120] [--log results.json]

Moro et al. 2007, Table 1, ran the igea model with particle textures of 256^2, 512^2 and 1024^2
(52,566, 227,130 and 1,009,540 particles) against field maps of 128^2 to 1024^2 on a GeForce
8800 GTX, and marked with * the settings whose simulation was not stable. This runs the same
grid on a UV sphere flowtex makes itself (128 x 64 segments; igea is not public domain), the
particles spread over the whole surface, for the field solver and, beside it, the exact
neighbour solver. The field solver works in its own atlas there, as "auto" chooses: the sphere's
UVs put each pole at a point per fan triangle (docs/FIELD_SOLVER.md, section 3). A step is one full solver step (fields or neighbour lists, density,
pressure, integration and surface walk), median over blocks of steps, device synchronised; on
CUDA it is replayed as a captured graph where the step can be captured. The paper's frame rates
are one step per frame.

Stability, the paper's *: a setting is marked * when its kernel spans fewer than
MIN_KERNEL_TEXELS texels or its density, read from the fields, is more than
MAX_DENSITY_ERROR off the exact pairwise sums (the solver's own check, on 256 particles), or when
the state goes non-finite or some particle runs faster than RUNAWAY_SPEEDS terminal speeds
during the run (--stability-frames runs whole frames too). Cases whose estimated time exceeds
--budget seconds are skipped and say so. Prints the table last; --log writes the raw results.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import numpy as np
import warp as wp

COUNTS = (52_566, 227_130, 1_009_540)
RESOLUTIONS = (128, 256, 512, 1024)
# the paper's Table 1 [frames per second], "*" where its simulation was not stable
PAPER_FPS = {
    52_566: {128: "32", 256: "53", 512: "27", 1024: "13"},
    227_130: {128: "7.5*", 256: "7.5", 512: "14", 1024: "7.0"},
    1_009_540: {128: "1.9*", 256: "1.9*", 512: "1.8", 1024: "3.2"},
}
PAPER_TEXTURE = {52_566: "256^2", 227_130: "512^2", 1_009_540: "1024^2"}
MIN_KERNEL_TEXELS = 1.5
MAX_DENSITY_ERROR = 0.10
RUNAWAY_SPEEDS = 10.0
POISSON_LIMIT = 300_000


def timed_steps(simulation, steps: int, device) -> tuple[float, str]:
    """Median time of one step [s] over blocks of ``steps`` steps, run as a bake runs them (one
    CUDA graph replay per step on a GPU)."""
    dt, _ = simulation.stable_dt()
    blocks = []
    for _ in range(3):
        wp.synchronize_device(device)
        start = time.perf_counter()
        simulation.run_steps(steps, dt)
        wp.synchronize_device(device)
        blocks.append((time.perf_counter() - start) / steps)
    return statistics.median(blocks), "graph" if simulation.capture else "uncaptured"


def run_case(surface, particles, state, solver: str, resolution: int | None, args, device) -> dict:
    from flowtex.scene import Scene
    from flowtex.simulation import Simulation

    row = {"solver": solver, "field_resolution": resolution, "particles": particles.particle_count}
    scene = Scene(particle_count=particles.particle_count, solver=solver, field_resolution=resolution or 256,
                  max_substeps=100_000)
    start = time.perf_counter()
    simulation = Simulation(surface, particles, state.clone(), scene)
    row["setup_s"] = time.perf_counter() - start
    # one step compiles every kernel; two more give the time a step takes, for the budget
    simulation.run_steps(1, 1e-6)
    wp.synchronize_device(device)
    start = time.perf_counter()
    simulation.run_steps(2, 1e-6)
    wp.synchronize_device(device)
    # doubled: at rest the first steps are cheaper than moving ones (lists, folds, caches)
    estimate = (time.perf_counter() - start)
    frame_steps = math.ceil(simulation.frame_dt / simulation.stable_dt()[0])
    total = estimate * (3 * args.steps + args.stability_frames * frame_steps)
    row["estimated_s"] = total
    if total > args.budget:
        row["skipped"] = f"estimated {total:.0f} s > budget {args.budget:.0f} s"
        return row
    step_s, mode = timed_steps(simulation, args.steps, device)
    row.update(step_ms=step_s * 1e3, steps_per_s=1.0 / step_s, timing=mode)
    finite = True
    for frame in range(args.stability_frames):
        try:
            simulation.advance_frame(frame + 2)
        except Exception as error:  # a blow-up is the measurement
            row["stability_error"] = str(error)[:160]
            finite = False
            break
    v = simulation.state.particle_v.numpy()
    finite &= bool(np.isfinite(v).all())
    speed = float(np.sqrt((v**2).sum(axis=1).max())) if finite else math.inf
    row["max_speed_terminal"] = speed / particles.terminal_speed
    diagnostics = simulation.solver.diagnostics()
    row["diagnostics"] = diagnostics
    reasons = []
    if not finite:
        reasons.append("non-finite")
    if row["max_speed_terminal"] > RUNAWAY_SPEEDS:
        reasons.append(f"speed {row['max_speed_terminal']:.0f}x terminal")
    if solver == "field":
        if diagnostics["field_kernel_texels"] < MIN_KERNEL_TEXELS:
            reasons.append(f"kernel {diagnostics['field_kernel_texels']:.1f} texels")
        error = diagnostics["field_vs_pairwise_error"]
        if error is not None and error > MAX_DENSITY_ERROR:
            reasons.append(f"density error {100 * error:.0f}%")
    row["unstable"] = reasons
    return row


def seed_everywhere(surface, count: int):
    """``count`` particles (within 1%) spread over the whole surface: Poisson-disk placement, as
    in a bake, up to POISSON_LIMIT, which places fewer than asked, so a second try asks for more;
    uniform random beyond (Poisson-disk placement of a million takes minutes)."""
    from flowtex.particles import seed_particles
    from flowtex.scene import Fluid, Scene, Source

    everywhere = Source(kind="sphere", center=(0.0, 0.0, 0.0), radius=10.0)
    poisson = count <= POISSON_LIMIT
    particles, state = seed_particles(surface, Scene(particle_count=count, fluids=[Fluid(source=everywhere)]),
                                      poisson=poisson)
    if particles.particle_count < 0.99 * count:
        asked = round(count * count / particles.particle_count)
        particles, state = seed_particles(surface, Scene(particle_count=asked, fluids=[Fluid(source=everywhere)]),
                                          poisson=poisson)
    return particles, state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--quick", action="store_true", help="the smallest particle count only, fewer steps")
    parser.add_argument("--counts", default=None, help="particle counts, comma-separated (default: the paper's three)")
    parser.add_argument("--budget", type=float, default=None,
                        help="skip a case whose estimated time exceeds this [s] (default 120 on the CPU, 600 on a GPU)")
    parser.add_argument("--steps", type=int, default=None, help="steps per timed block (default 10 on the CPU, 100 on a GPU)")
    parser.add_argument("--stability-frames", type=int, default=0, help="whole frames (1/24 s) run after timing")
    parser.add_argument("--log", type=Path, help="write the raw results as JSON")
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    device = wp.get_device(args.device)
    if args.budget is None:
        args.budget = 600.0 if device.is_cuda else 120.0
    if args.steps is None:
        args.steps = (100 if device.is_cuda else 10) // (2 if args.quick else 1)
    counts = COUNTS[:1] if args.quick else COUNTS
    if args.counts:
        counts = tuple(int(c) for c in args.counts.split(","))

    from flowtex.primitives import uv_sphere
    from flowtex.surface import Surface

    name = getattr(device, "name", str(device))
    results = {"device": str(device), "device_name": name, "date": time.strftime("%Y-%m-%d"),
               "warp": wp.config.version, "mesh": "uv_sphere(128, 64)", "steps_per_block": args.steps,
               "budget_s": args.budget, "cases": []}
    with wp.ScopedDevice(device):
        surface = Surface.from_mesh(uv_sphere(segments=128, rings=64), device=device)
        for count in counts:
            start = time.perf_counter()
            particles, state = seed_everywhere(surface, count)
            seed_s = time.perf_counter() - start
            for solver, resolution in [("neighbor", None)] + [("field", r) for r in RESOLUTIONS]:
                row = run_case(surface, particles, state, solver, resolution, args, device)
                row["requested"] = count
                row["seed_s"] = seed_s
                print(json.dumps(row), flush=True)
                results["cases"].append(row)
    if args.log:
        args.log.write_text(json.dumps(results, indent=2))
    print_table(results, counts)


def cell(row: dict | None) -> str:
    if row is None:
        return "-"
    if "skipped" in row:
        return f"skipped (est. {row['estimated_s']:.0f} s)"
    mark = "*" if row["unstable"] else ""
    return f"{row['steps_per_s']:.3g}{mark}"


def print_table(results: dict, counts) -> None:
    def find(solver, resolution, count):
        for row in results["cases"]:
            if row["solver"] == solver and row["field_resolution"] == resolution and row["requested"] == count:
                return row
        return None

    print(f"\n{results['device_name']} ({results['device']}), {results['date']}, Warp {results['warp']}; "
          f"{results['mesh']}, particles over the whole surface")
    header = " | ".join(f"({'abc'[k]}) {count:,}: paper [fps] | ours [steps/s]" for k, count in enumerate(counts))
    print(f"\n| field maps | {header} |")
    print("|---|" + "---|---|" * len(counts))
    for resolution in RESOLUTIONS:
        cells = " | ".join(f"{PAPER_FPS.get(c, {}).get(resolution, '-')} | {cell(find('field', resolution, c))}" for c in counts)
        print(f"| {resolution}^2 | {cells} |")
    cells = " | ".join(f"- | {cell(find('neighbor', None, c))}" for c in counts)
    print(f"| neighbour solver | {cells} |")
    print("\n* paper: not stable; ours: kernel under 1.5 texels, density more than 10% off the pairwise sums, "
          "or a runaway. Details:")
    print("\n| particles | solver | kernel [texels] | field vs pairwise density | step [ms] | timing | unstable because |")
    print("|---|---|---|---|---|---|---|")
    for row in results["cases"]:
        if "skipped" in row:
            print(f"| {row['particles']:,} | {row['solver']} {row['field_resolution'] or ''} | | | | "
                  f"{row['skipped']} | |")
            continue
        d = row["diagnostics"]
        texels = f"{d['field_kernel_texels']:.2f}" if "field_kernel_texels" in d else "-"
        error = d.get("field_vs_pairwise_error")
        error = f"{100 * error:.1f}%" if error is not None else "-"
        print(f"| {row['particles']:,} | {row['solver']} {row['field_resolution'] or ''} | {texels} | {error} | "
              f"{row['step_ms']:.1f} | {row['timing']} | {', '.join(row['unstable']) or '-'} |")


if __name__ == "__main__":
    main()
