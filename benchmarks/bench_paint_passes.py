"""What each paint pass (issue 17) adds to a step, on any device.

    python benchmarks/bench_paint_passes.py [--device cuda] [--counts 31000,1000000]
                                            [--solvers neighbor,field] [--mesh spot.obj] [--log out.json]

For each solver and particle count, the full step (``flowtex.benchmark.time_step``, what ``flowtex
bench`` times: one CUDA graph replay a step on a GPU, medians of blocks) after ``--warmup-steps``
steps (the same for every row; two frames of a viscous paint at 1M particles are 28,000 steps) of
the same particles under fluids that differ by one effect each: none (a neutral ``Fluid()``), the
default paint's laminar viscosity, its surface tension, its adhesion (which also builds the drip
pass on a mesh with undersides), the whole default paint (``flowtex.scene.paint()``), and that paint
with a film (deposit and drying). A pass's cost is its row's step against the row without it; the
field solver runs at its ``auto`` resolution. Prints a table; --log writes the raw rows.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import warp as wp

# The film's keys as samples/paint_drips.toml sets them.
FILM = {"deposit_rate": 1.0e-4, "drying_time": 6.0, "film_thickness": 0.002}


def variants() -> list[tuple[str, str, dict]]:
    """(name, the row it is measured against, the fluid's keys)."""
    from flowtex.scene import PAINT

    return [
        ("none", "", {}),
        ("viscosity", "none", {"viscosity": PAINT["viscosity"]}),
        ("tension", "none", {"surface_tension": PAINT["surface_tension"]}),
        ("adhesion and drips", "none", {"adhesion": PAINT["adhesion"]}),
        ("default paint", "none", dict(PAINT)),
        ("paint with a film", "default paint", {**PAINT, **FILM}),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--counts", default="31000,1000000")
    parser.add_argument("--solvers", default="neighbor,field")
    parser.add_argument("--mesh", type=Path, default=Path("../shared/meshes/spot_triangulated.obj"))
    parser.add_argument("--variants", help="comma-separated names to run (default: all)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup-steps", type=int, default=300)
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    from flowtex.benchmark import time_step
    from flowtex.mesh_io import load_mesh
    from flowtex.scene import Fluid, Scene

    mesh = load_mesh(args.mesh)
    chosen = set(args.variants.split(",")) if args.variants else None
    rows = []
    for solver in args.solvers.split(","):
        for count in (int(c) for c in args.counts.split(",")):
            for name, against, keys in variants():
                if chosen is not None and name not in chosen:
                    continue
                scene = Scene(particle_count=count, solver=solver, fluids=[Fluid(name="paint", **keys)])
                start = time.perf_counter()
                timing = time_step(mesh, scene, args.device, args.repeats, args.warmup_steps)
                row = {"variant": name, "against": against, **asdict(timing), "wall_s": time.perf_counter() - start}
                print(json.dumps(row), flush=True)
                rows.append(row)
    results = {"device": str(wp.get_device(args.device)), "mesh": args.mesh.name, "date": time.strftime("%Y-%m-%d"),
               "rows": rows}
    if args.log:
        args.log.write_text(json.dumps(results, indent=2))
    print(f"\n{results['device']}, {args.mesh.name}, {results['date']}")
    print("\n| solver | particles | fluid | step [ms] | against | pass cost [ms] | steps a frame |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        base = next((b for b in rows if b["variant"] == r["against"] and b["solver"] == r["solver"]
                     and b["particles"] == r["particles"]), None)
        cost = f"{r['step_ms'] - base['step_ms']:+.4f}" if base else ""
        print(f"| {r['solver']} | {r['particles']:,} | {r['variant']} | {r['step_ms']:.4f} | {r['against']} | {cost} "
              f"| {r['steps_per_frame']} |")


if __name__ == "__main__":
    main()
