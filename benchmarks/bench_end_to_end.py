"""The end-to-end bake of issue 7: simulation, bake and image writing together, as a user runs it.

    python benchmarks/bench_end_to_end.py [--device cuda] [--particles 1000000] [--resolution 2048]
                                          [--frames 240] [--mesh PATH] [--solver neighbor]
                                          [--out FOLDER [--resume]] [--log results.json]

Bakes the default scene (colour, stain and wetness maps) with the given particle count, texture
size and frame count through ``flowtex.bake.bake``, the call ``flowtex bake`` makes, on a UV
sphere of 128 x 64 segments (or ``--mesh``), into a temporary folder (or ``--out``, kept). The
pipeline's report says how long producing the frames (simulation and bake) and encoding them
(the writer's threads) took, and which of the two bounded the bake. A small bake first compiles
the kernels, so the timed bake is warm. Prints progress every tenth of the frames and a table
last; ``--log`` keeps the raw report.

A bake longer than one sitting (a device lent for ten minutes a call) runs in parts: stop it
with SIGINT (``timeout -s INT 500 python ...``), which keeps its frames, checkpoint and report,
and go on with ``--out`` the same folder and ``--resume``; each part prints its own table, and
the bake's time is their sum.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import warp as wp


def run_bake(mesh, scene, device: str, out: Path, progress=None, resume: bool = False) -> tuple[dict, float]:
    """The bake's report and wall time; an interrupted bake's report is the one it left on disk."""
    from flowtex.bake import bake

    start = time.perf_counter()
    try:
        report = bake(mesh, scene, out_dir=out, device=device, progress=progress, resume=resume).report
    except KeyboardInterrupt:
        report = json.loads((out / "report.json").read_text())
    return report, time.perf_counter() - start


def folder_bytes(folder: Path) -> int:
    return sum(path.stat().st_size for path in folder.glob("*.png"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--particles", type=int, default=1_000_000)
    parser.add_argument("--resolution", type=int, default=2048)
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--solver", default="neighbor")
    parser.add_argument("--mesh", type=Path, help="a mesh file (default: a UV sphere)")
    parser.add_argument("--out", type=Path, help="keep the images here (default: a temporary folder)")
    parser.add_argument("--resume", action="store_true", help="go on with the interrupted bake in --out")
    parser.add_argument("--log", type=Path, help="write the raw report and timings as JSON here")
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    from flowtex.mesh_io import load_mesh
    from flowtex.primitives import uv_sphere
    from flowtex.scene import Scene

    mesh = load_mesh(args.mesh) if args.mesh else uv_sphere(segments=128, rings=64)
    scene = Scene(particle_count=args.particles, resolution=args.resolution, frames=args.frames, solver=args.solver,
                  max_substeps=100_000)
    step = max(1, args.frames // 10)

    def progress(done: int, total: int) -> None:
        if done % step == 0 or done == total:
            print(f"frame {done}/{total}, {time.perf_counter() - started:.1f} s", flush=True)

    with tempfile.TemporaryDirectory(prefix="flowtex_end_to_end_") as tmp:
        run_bake(mesh, Scene(particle_count=1000, resolution=256, frames=2, solver=args.solver), args.device,
                 Path(tmp) / "warmup")
        out = args.out or Path(tmp) / "bake"
        started = time.perf_counter()
        report, wall = run_bake(mesh, scene, args.device, out, progress, resume=args.resume)
        written = folder_bytes(out)
    if args.log:
        args.log.write_text(json.dumps({"wall_s": wall, "png_bytes": written, "report": report}, indent=2, default=str))

    timings, pipeline, steps = report["timings_s"], report["pipeline"], report["steps"]["steps"]
    particles = report["particles"]["count"]
    simulate = timings.get("simulate", 0.0)
    # a resumed part's step count includes the parts before it
    rate = "-" if "resumed_at_frame" in report else f"{particles * steps / max(simulate, 1e-9):.3g}"
    print(f"\n{report['device']} ({wp.get_device(args.device).name}); host {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; {time.strftime('%Y-%m-%d')}")
    part = f"{report['status']}, frames {report.get('resumed_at_frame', 1)} to {report['frames_written']}"
    print(f"\n{particles} particles ({args.solver}), {args.resolution}^2, {args.frames} frames "
          f"({', '.join(scene.maps)}); this part: {part}, {len(report['files'])} images; "
          f"{written / 2**20:.0f} MiB of PNG in the folder")
    print("\n| wall [s] | seed | setup | simulate | bake | encode (sum) | encode per worker | waited for writer "
          "| steps, whole bake | particle-steps/s in simulate | frames/s | bound by |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print(f"| {wall:.1f} | {timings.get('seed', 0.0):.1f} | {timings.get('setup', 0.0):.1f} | {simulate:.1f} "
          f"| {timings.get('bake', 0.0):.1f} | {pipeline['encode_s']:.1f} ({pipeline['encode_workers']} threads) "
          f"| {pipeline['encode_per_worker_s']:.1f} | {pipeline['wait_for_writer_s']:.1f} | {steps} "
          f"| {rate} | {len(report['files']) / len(scene.maps) / wall:.1f} | {pipeline['bound_by']} |")


if __name__ == "__main__":
    main()
