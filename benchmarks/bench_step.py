"""Step and bake timings of flowtex's solvers on any device (issue 7).

    python benchmarks/bench_step.py [--device cuda] [--counts 31000,227000,1000000,4000000]
                                    [--meshes ../shared/meshes] [--probe path/to/probe_flat_sph.py]

For each mesh (a UV sphere, and the Stanford bunny when the shared meshes are there), solver and
particle count: the full surface step (forces, integration with surface walking) as a bake runs it,
one CUDA graph replay a step on a GPU; then the bake of one frame of 227k particles (the splat
kernel alone, and Baker.bake: maps composed and copied to the host) at 1024^2, 2048^2 and 4096^2.
The timings are flowtex.benchmark's, those of ``flowtex bench``: medians of blocks of steps after a
warm-up frame, the device synchronised; up to 300k particles placed as in a bake (Poisson disk),
beyond that at random, which clumps them a little and makes a step somewhat dearer. The flat-SPH
probe of ../shared/gpu runs first on the same device, as the baseline. Prints a table last; --log
writes the raw results.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import warp as wp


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
    from flowtex.benchmark import time_frame, time_step
    from flowtex.mesh_io import load_mesh
    from flowtex.primitives import uv_sphere
    from flowtex.scene import Scene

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
                row = {"mesh": name, **asdict(time_step(mesh, Scene(particle_count=count, solver=solver), args.device,
                                                        args.repeats))}
                print(json.dumps(row), flush=True)
                results["steps"].append(row)
    results["bakes"] = []
    for resolution in (int(r) for r in args.resolutions.split(",") if r):
        scene = Scene(particle_count=227000, resolution=resolution, maps=("color", "stain", "wetness", "flow"))
        row = asdict(time_frame(meshes[0][1], scene, args.device, args.repeats))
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
    print("\n| bake of one frame | particles | texels covered | splat kernel [ms] | whole frame, images on the host [ms] |")
    print("|---|---|---|---|---|")
    for r in results["bakes"]:
        print(f"| {r['resolution']}^2 | {r['particles']} | {r['texels']} | {r['splat_ms']:.2f} | {r['frame_ms']:.1f} |")


if __name__ == "__main__":
    main()
