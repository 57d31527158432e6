"""Every validation case for both solvers at study sizes: errors, steps and wall time (issue 5).

    python benchmarks/validation_cases.py [--device cpu|cuda] [--out DIR] [--quick]
                                          [--cases NAME,...] [--particles 2000,8000] [--field-resolutions auto,256,512]

Runs ``flowtex.study.run_study`` on each case of ``flowtex.validation.CASES`` (docs/ACCURACY.md,
"Validation cases") over both solvers, the particle counts and, for the field solver, the field
resolutions: larger than the tests' 500 particles. Each case's runs go to ``DIR/<case>/``
(``study.csv``, ``study.png``: error against wall time, the Pareto front marked); all of them
together to ``DIR/validation_cases.csv`` and ``.json`` (every error and detail of every run) and
``DIR/table.txt``, the table printed last. Wall time is the simulation's alone (device
synchronised, no setup, no measuring), after a small warm-up run of each solver. --quick runs
1000 particles and 256^2 fields, under a minute on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import warp as wp

from flowtex.cli import comma_list
from flowtex.study import StudyGrid, format_table, result_rows, run_study, write_rows
from flowtex.study import Settings
from flowtex.validation import CASES

# three particle counts, so that study.orders fits a convergence order in the particle spacing
PARTICLES = (2000, 8000, 32000)
FIELD_RESOLUTIONS = (256, 512)
QUICK_PARTICLES = (1000,)
QUICK_FIELD_RESOLUTIONS = (256,)
# the measures the table shows beside each case's headline error (all are in the CSV and JSON)
SHOWN = {
    "poiseuille_uniform": ("centre_speed", "cross_flow_max"),
    "poiseuille_stretched": ("centre_speed", "cross_flow_max"),
    "hydrostatic": ("pressure_shape_l2", "velocity_rms"),
    "geodesic_sphere": ("great_circle_deviation", "speed_drift"),
    "geodesic_torus": ("clairaut_drift", "speed_drift"),
    "dye_rotation": ("dye_conservation", "position_rms"),
}


def warm_up(device) -> None:
    """A small run with each solver, not measured: on a fresh machine kernels compile on first
    use, and the few a frame launches that setup does not (a CUDA graph's capture, the time step's
    planning) would count in the first case's time."""
    for solver in ("neighbor", "field"):
        CASES["geodesic_sphere"](Settings(solver=solver, particle_count=100, field_resolution=64), device)


def format_results(results) -> str:
    """The terminal table: per run the case's headline error (its first), the measures SHOWN
    beside it, steps and wall time; a failed run says why."""
    lines = [f"{'case':<21}{'solver':<9}{'field':>6}{'kernel':>7}{'particles':>10}  {'error':<30}"
             f"{'other measures':<52}{'steps':>7}{'wall s':>9}"]
    for r in results:
        s = r.settings
        field = str(s.field_resolution) if s.solver == "field" else "-"
        # the field solver's median kernel radius [texels]
        kernel = r.details.get("field_kernel_texels")
        kernel = "-" if kernel is None else f"{kernel:.1f}"
        if math.isfinite(r.error):
            error = f"{next(iter(r.errors), '')} {r.error:.3g}"
            other = ", ".join(f"{name} {r.errors[name]:.2g}" for name in SHOWN.get(r.case, ()) if name in r.errors)
            wall = f"{r.wall_seconds:.2f}"
        else:
            error, other, wall = "failed", str(r.details.get("failure", ""))[:50], "-"
        lines.append(f"{r.case:<21}{s.solver:<9}{field:>6}{kernel:>7}"
                     f"{r.details.get('particles') or s.particle_count:>10}  {error:<30}{other:<52}{r.steps:>7}{wall:>9}")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--device", default="cpu", help="Warp device")
    parser.add_argument("--out", type=Path, default=Path("validation_cases"), help="output folder")
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_PARTICLES} particles and {QUICK_FIELD_RESOLUTIONS} fields")
    parser.add_argument("--cases", type=comma_list(str), default=tuple(CASES),
                        help="the cases to run, comma-separated")
    parser.add_argument("--particles", type=comma_list(int), default=PARTICLES,
                        help="particle counts, comma-separated (--quick: 1000)")
    parser.add_argument("--field-resolutions", type=comma_list(lambda text: "auto" if text == "auto" else int(text)),
                        default=FIELD_RESOLUTIONS, help="the field solver's resolutions (--quick: 256)")
    args = parser.parse_args()
    unknown = set(args.cases) - set(CASES)
    if unknown:
        parser.error(f"unknown cases {', '.join(sorted(unknown))}; choose from {', '.join(CASES)}")
    wp.config.log_level = wp.LOG_WARNING
    grid = StudyGrid(solvers=("neighbor", "field"),
                     particle_counts=QUICK_PARTICLES if args.quick else args.particles,
                     field_resolutions=QUICK_FIELD_RESOLUTIONS if args.quick else args.field_resolutions)

    warm_up(args.device)
    results, orders = [], []
    for name in args.cases:
        study = run_study(name, grid, out_dir=args.out / name, device=args.device,
                          progress=lambda done, total: print(f"{name}: {done}/{total}", file=sys.stderr))
        results += study.results
        print(format_table(study), file=sys.stderr)
        orders += [{"case": name, **order} for order in study.orders]
    columns, rows = result_rows(results)
    write_rows(columns, rows, args.out / "validation_cases.csv")
    device = wp.get_device(args.device)
    record = {"device": device.alias, "device_name": device.name, "warp": wp.config.version,
              "grid": dataclasses.asdict(grid), "runs": rows, "orders": orders}
    (args.out / "validation_cases.json").write_text(json.dumps(record, indent=2, default=str) + "\n", encoding="utf-8")
    table = format_results(results)
    (args.out / "table.txt").write_text(table + "\n", encoding="utf-8")
    print(f"wrote {args.out}/validation_cases.csv, .json, table.txt and a study per case", file=sys.stderr)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
