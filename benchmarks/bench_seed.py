"""Poisson-disk seeding of the default scene: wall time, and the particles it places (issue 7).

    python benchmarks/bench_seed.py [--counts 300000,1000000] [--repeats 3] [--before DIR] [--log results.json]

Seeds the default scene (`flowtex.particles.seed_particles`, Poisson disk) with each particle
count on the end-to-end benchmark's UV sphere (128 x 64 segments), on the host, as every bake
does before its first step. Each timing runs in a fresh process, so that no run inherits
another's memory. With ``--before DIR`` (a checkout of older flowtex code, say from
``git worktree add``) the older code's seeding runs in turn with this checkout's, in the same
benchmark run, and the table says whether both placed the same particles, bit for bit.
Prints a table last; ``--log`` writes the raw timings as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# what one timing process runs: seed, then print the wall time and a digest of where the particles are
SEED_ONE = """
import hashlib, json, sys, time
import warp as wp
wp.config.quiet = True
from flowtex.particles import seed_particles
from flowtex.primitives import uv_sphere
from flowtex.scene import Scene
from flowtex.surface import Surface
surface = Surface.from_mesh(uv_sphere(segments=128, rings=64), device="cpu")
start = time.perf_counter()
particles, state = seed_particles(surface, Scene(particle_count=int(sys.argv[1])))
seconds = time.perf_counter() - start
digest = hashlib.sha256()
for array in (state.particle_face, state.particle_bary, state.particle_x):
    digest.update(array.numpy().tobytes())
import flowtex
print(json.dumps({"seconds": seconds, "placed": particles.particle_count, "digest": digest.hexdigest(),
                  "module": flowtex.__file__}))
"""


def seed_once(code: Path, count: int) -> dict:
    # the code's folder first on the path, the caller's path after it (warp may live there, not in site-packages)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(code), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([sys.executable, "-c", SEED_ONE, str(count)], env=env, cwd=code, capture_output=True,
                          text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="300000,1000000")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--before", type=Path, help="older flowtex code to run in turn with this checkout's")
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    codes = {"before": args.before, "this checkout": REPO} if args.before else {"this checkout": REPO}
    runs = []
    for count in (int(c) for c in args.counts.split(",")):
        for repeat in range(args.repeats):
            for name, code in codes.items():
                run = {"code": name, "count": count, "repeat": repeat, **seed_once(code, count)}
                runs.append(run)
                print(f"{name}: {count} particles, run {repeat + 1}: {run['seconds']:.2f} s", flush=True)
    host = f"{platform.machine()}, {os.cpu_count()} cores"
    if args.log:
        args.log.write_text(json.dumps({"host": host, "runs": runs}, indent=2) + "\n", encoding="utf-8")
    print(f"\nseeding on the host ({host}); median of {args.repeats} runs each\n")
    print("| code | particles asked | placed | seconds (median) | runs [s] | same particles as the first code |")
    print("|---|---|---|---|---|---|")
    for count in sorted({r["count"] for r in runs}):
        first = None
        for name in codes:
            mine = [r for r in runs if r["code"] == name and r["count"] == count]
            first = first or mine[0]["digest"]
            same = "yes" if all(r["digest"] == first for r in mine) else "no"
            seconds = [r["seconds"] for r in mine]
            print(f"| {name} | {count:,} | {mine[0]['placed']:,} | {statistics.median(seconds):.2f} | "
                  f"{', '.join(f'{s:.1f}' for s in seconds)} | {same} |")


if __name__ == "__main__":
    main()
