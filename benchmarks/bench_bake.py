"""Bake timings on this machine: the default bake of spot (cold and warm) and a UV sphere against
Blender's Dynamic Paint figures from issue 2.

    python benchmarks/bench_bake.py [--meshes ../shared/meshes] [--device cpu]

Cold runs use an empty Warp kernel cache (every kernel compiled); warm runs reuse it. The UV
sphere has Blender's layout at 64 segments x 32 rings (2048 faces, 3968 triangles) and bakes
colour and wetness, the maps Dynamic Paint writes. Prints a table last.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Dynamic Paint on this machine (issue 2): 2k-face UV sphere, 60 frames.
BLENDER_SECONDS = {512: 4.8, 1024: 30.0}
# particles per resolution: a spacing of about three texels at the equator
SPHERE_PARTICLES = {512: 800, 1024: 1200}


def cli_bake(mesh: Path, out: Path, device: str, cwd: Path | None = None, **env: str) -> dict:
    """``flowtex bake MESH -q`` in a process of its own, started in ``cwd`` with ``env`` added to
    its environment: the process's wall time, the report's phases, steps and particles."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "flowtex.cli", "bake", str(mesh), "-o", str(out), "-q", "--device", device],
                   check=True, env=dict(os.environ, **env), cwd=cwd)
    wall = time.perf_counter() - start
    report = json.loads((out / "report.json").read_text())
    return {"process_wall": wall, **report["timings_s"], "steps": report["steps"]["steps"],
            "particles": report["particles"]["count"]}


def sphere_bake(resolution: int, device: str, out: Path, repeats: int = 3) -> dict:
    from flowtex.bake import bake
    from flowtex.primitives import uv_sphere
    from flowtex.scene import Scene

    scene = Scene(frames=60, resolution=resolution, particle_count=SPHERE_PARTICLES[resolution], maps=("color", "wetness"))
    mesh = uv_sphere(segments=64, rings=32)
    bake(mesh, Scene(frames=2, resolution=resolution, particle_count=100), out_dir=out / "warmup", device=device)
    runs = []
    for repeat in range(repeats):
        start = time.perf_counter()
        result = bake(mesh, scene, out_dir=out / f"sphere{resolution}_{repeat}", device=device)
        runs.append({"wall": time.perf_counter() - start, **result.report["timings_s"],
                     "steps": result.report["steps"]["steps"]})
    # the median run by wall time, with every run kept in the log
    median = sorted(runs, key=lambda r: r["wall"])[len(runs) // 2]
    return {**median, "runs": runs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=Path, default=Path(os.environ.get("FLOWTEX_TEST_MESHES", "../shared/meshes")))
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--log", type=Path, default=None, help="write the raw results as JSON here")
    args = parser.parse_args()
    spot = args.meshes / "spot_triangulated.obj"
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = tmp / "warp-cache"
        rows["spot cold"] = cli_bake(spot, tmp / "cold", args.device, WARP_CACHE_PATH=str(cache))
        rows["spot warm"] = cli_bake(spot, tmp / "warm", args.device, WARP_CACHE_PATH=str(cache))
        for resolution in (512, 1024):
            rows[f"sphere {resolution}"] = sphere_bake(resolution, args.device, tmp)
    if args.log:
        args.log.write_text(json.dumps(rows, indent=2))
    print(f"\ndevice {args.device}; {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{time.strftime('%Y-%m-%d')}")
    print("\n| run | process [s] | bake() [s] | load | seed | texel map | setup | simulate | bake | steps |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in ("spot cold", "spot warm"):
        r = rows[name]
        print(f"| default bake of spot, {name.split()[1]} | {r['process_wall']:.2f} | {r['wall']:.2f} | {r['load']:.2f} "
              f"| {r['seed']:.2f} | {r['texel_map']:.2f} | {r['setup']:.2f} | {r['simulate']:.2f} | {r['bake']:.2f} "
              f"| {r['steps']} |")
    print("\n| UV sphere, 60 frames | particles | flowtex wall [s], median of 3 | Blender Dynamic Paint [s] | speed-up |")
    print("|---|---|---|---|---|")
    for resolution in (512, 1024):
        r = rows[f"sphere {resolution}"]
        print(f"| {resolution}^2 color + wetness | {SPHERE_PARTICLES[resolution]} | {r['wall']:.2f} "
              f"| {BLENDER_SECONDS[resolution]} | {BLENDER_SECONDS[resolution] / r['wall']:.1f}x |")


if __name__ == "__main__":
    main()
