"""Step and bake timings of flowtex's solvers on any device (issue 7).

    python benchmarks/bench_step.py [--device cuda] [--counts 31000,227000,1000000,4000000]
                                    [--meshes ../shared/meshes] [--probe path/to/probe_flat_sph.py]

For each mesh (a UV sphere, and the Stanford bunny when the shared meshes are there), solver and
particle count: the full surface step (neighbour lists, density, pressure, integration with
surface walking), median of many repetitions after warm-up, device synchronised, run as a bake
runs it (Simulation.run_steps: one CUDA graph replay per step on a GPU). Then the bake of one
frame (the gather kernel alone, and Baker.bake: maps composed and copied to the host) at 1024^2,
2048^2 and 4096^2. The
flat-SPH probe of ../shared/gpu runs first in the same process's device, as the baseline.
Up to 300k particles are placed as in a bake (Poisson disk); beyond, uniformly at random
(Poisson-disk placement of millions takes minutes), which clumps them a little and makes a step
somewhat dearer. Prints a table last; --log writes the raw results.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import warp as wp

POISSON_LIMIT = 300_000


def median_ms(run, repeats: int, inner: int) -> float:
    """Median over ``repeats`` blocks of ``inner`` calls, in ms per call, device synchronised."""
    times = []
    for _ in range(repeats):
        wp.synchronize()
        start = time.perf_counter()
        for _ in range(inner):
            run()
        wp.synchronize()
        times.append((time.perf_counter() - start) / inner * 1e3)
    return statistics.median(times)


def step_timings(mesh, name: str, count: int, device: str, solver: str, repeats: int) -> dict:
    from flowtex.particles import seed_particles
    from flowtex.scene import Scene
    from flowtex.simulation import Simulation
    from flowtex.surface import Surface

    surface = Surface.from_mesh(mesh, device=device)
    scene = Scene(particle_count=count, solver=solver, max_substeps=100_000)
    start = time.perf_counter()
    particles, state = seed_particles(surface, scene, poisson=count <= POISSON_LIMIT)
    seed_s = time.perf_counter() - start
    simulation = Simulation(surface, particles, state, scene)
    # a frame of adaptive steps relaxes the random placement's clumps before timing
    simulation.advance_frame(2)
    dt, _ = simulation.stable_dt()
    inner = max(2, min(200, int(2e6 // count)))
    result = {"mesh": name, "solver": solver, "particles": particles.particle_count, "seed_s": seed_s,
              "captured": simulation.capture,
              "step_ms": median_ms(lambda: simulation.run_steps(inner, dt), repeats, 1) / inner}
    result["particle_steps_per_s"] = particles.particle_count / (result["step_ms"] * 1e-3)
    return result


def bake_timings(mesh, count: int, resolution: int, device: str, repeats: int) -> dict:
    from flowtex.baker import Baker
    from flowtex.particles import seed_particles
    from flowtex.scene import Scene
    from flowtex.surface import Surface
    from flowtex.texels import build_texel_map

    surface = Surface.from_mesh(mesh, device=device)
    scene = Scene(particle_count=count, resolution=resolution, maps=("color", "stain", "wetness", "flow"))
    particles, state = seed_particles(surface, scene, poisson=False)
    texel_map = build_texel_map(mesh.face_uvs, resolution, device=device)
    baker = Baker(surface, particles, texel_map, scene, mesh)
    baker.bake(state)
    return {"resolution": resolution, "particles": particles.particle_count, "texels": baker.texel_count,
            "gather_ms": median_ms(lambda: baker.gather(state), repeats, 3),
            "bake_ms": median_ms(lambda: baker.bake(state), max(3, repeats // 3), 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--counts", default="31000,227000,1000000,4000000")
    parser.add_argument("--resolutions", default="1024,2048,4096")
    parser.add_argument("--solvers", default="neighbor")
    parser.add_argument("--meshes", type=Path, default=Path(os.environ.get("FLOWTEX_TEST_MESHES", "../shared/meshes")))
    parser.add_argument("--probe", type=Path, default=Path("../shared/gpu/probe_flat_sph.py"))
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    from flowtex.mesh_io import load_mesh
    from flowtex.primitives import uv_sphere

    results: dict = {"device": str(wp.get_device(args.device)), "date": time.strftime("%Y-%m-%d")}
    if args.probe.is_file():
        probe = subprocess.run([sys.executable, str(args.probe), args.device], capture_output=True, text=True)
        results["probe"] = probe.stdout.strip().splitlines()[-6:]
    meshes = [("sphere", uv_sphere(segments=128, rings=64))]
    if (args.meshes / "bunny.off").is_file():
        meshes.append(("bunny", load_mesh(args.meshes / "bunny.off")))
    results["steps"] = []
    for solver in args.solvers.split(","):
        for name, mesh in meshes:
            for count in (int(c) for c in args.counts.split(",")):
                row = step_timings(mesh, name, count, args.device, solver, args.repeats)
                print(json.dumps(row), flush=True)
                results["steps"].append(row)
    results["bakes"] = []
    for resolution in (int(r) for r in args.resolutions.split(",") if r):
        row = bake_timings(meshes[0][1], 227000, resolution, args.device, args.repeats)
        print(json.dumps(row), flush=True)
        results["bakes"].append(row)
    if args.log:
        args.log.write_text(json.dumps(results, indent=2))

    print(f"\n{results['device']}, {results['date']}")
    for line in results.get("probe", []):
        print(f"probe: {line}")
    print("\n| mesh | solver | particles | step [ms] | as CUDA graphs | particle-steps/s |")
    print("|---|---|---|---|---|---|")
    for r in results["steps"]:
        print(f"| {r['mesh']} | {r['solver']} | {r['particles']} | {r['step_ms']:.4f} | {'yes' if r['captured'] else 'no'} "
              f"| {r['particle_steps_per_s']:.3g} |")
    print("\n| bake of one frame | particles | texels covered | gather kernel [ms] | whole frame, images on the host [ms] |")
    print("|---|---|---|---|---|")
    for r in results["bakes"]:
        print(f"| {r['resolution']}^2 | {r['particles']} | {r['texels']} | {r['gather_ms']:.2f} | {r['bake_ms']:.1f} |")


if __name__ == "__main__":
    main()
