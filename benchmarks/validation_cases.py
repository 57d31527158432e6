"""Every validation case for both solvers at study sizes: errors, steps and wall time (issue 5).

    python benchmarks/validation_cases.py [--device cpu|cuda] [--out DIR] [--quick]
                                          [--cases NAME,...] [--particles 2000,8000] [--field-resolutions 256,512]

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
import csv
import dataclasses
import json
import math
import sys
from pathlib import Path

import warp as wp

from flowtex.study import StudyGrid, format_table, run_study
from flowtex.validation import CASES, Settings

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


def rows_of(results) -> list[dict]:
    """One flat row per run: the settings, every error, steps, wall time, and the details; None
    where a failed run has no number."""
    rows = []
    for r in results:
        s = r.settings
        row = {"case": r.case, "solver": s.solver, "particle_count": s.particle_count,
               "particles": r.details.get("particles"),
               "field_resolution": s.field_resolution if s.solver == "field" else None,
               "error_name": next(iter(r.errors), None), "error": r.error,
               **{f"error.{k}": v for k, v in r.errors.items()},
               "steps": r.steps, "wall_seconds": r.wall_seconds,
               **{f"details.{k}": v for k, v in r.details.items()}}
        rows.append({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()})
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with path.open("w", newline="", encoding="utf-8") as file:
        writer = csv.DictWriter(file, fieldnames=columns, restval="", lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)


def format_rows(rows: list[dict]) -> str:
    lines = [f"{'case':<21}{'solver':<9}{'field':>6}{'kernel':>7}{'particles':>10}  {'error':<30}"
             f"{'other measures':<52}{'steps':>7}{'wall s':>9}"]
    for row in rows:
        field = str(row["field_resolution"] or "-")
        # the field solver's median kernel radius [texels]
        kernel = row.get("details.field_kernel_texels")
        kernel = "-" if kernel is None else f"{kernel:.1f}"
        if row["error"] is not None:
            error = f"{row['error_name']} {row['error']:.3g}"
            other = ", ".join(f"{name} {row[f'error.{name}']:.2g}" for name in SHOWN.get(row["case"], ())
                              if f"error.{name}" in row)
            wall = f"{row['wall_seconds']:.2f}"
        else:
            error, other, wall = "failed", str(row.get("details.failure", ""))[:50], "-"
        lines.append(f"{row['case']:<21}{row['solver']:<9}{field:>6}{kernel:>7}"
                     f"{row['particles'] or row['particle_count']:>10}  {error:<30}{other:<52}{row['steps']:>7}{wall:>9}")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--device", default="cpu", help="Warp device")
    parser.add_argument("--out", type=Path, default=Path("validation_cases"), help="output folder")
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_PARTICLES} particles and {QUICK_FIELD_RESOLUTIONS} fields")
    parser.add_argument("--cases", type=lambda text: tuple(text.split(",")), default=tuple(CASES),
                        help="the cases to run, comma-separated")
    parser.add_argument("--particles", type=lambda text: tuple(int(v) for v in text.split(",")), default=PARTICLES,
                        help="particle counts, comma-separated (--quick: 1000)")
    parser.add_argument("--field-resolutions", type=lambda text: tuple(int(v) for v in text.split(",")),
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
    rows = rows_of(results)
    write_csv(rows, args.out / "validation_cases.csv")
    device = wp.get_device(args.device)
    record = {"device": device.alias, "device_name": device.name, "warp": wp.config.version,
              "grid": dataclasses.asdict(grid), "runs": rows, "orders": orders}
    (args.out / "validation_cases.json").write_text(json.dumps(record, indent=2, default=str) + "\n", encoding="utf-8")
    table = format_rows(rows)
    (args.out / "table.txt").write_text(table + "\n", encoding="utf-8")
    print(f"wrote {args.out}/validation_cases.csv, .json, table.txt and a study per case", file=sys.stderr)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
