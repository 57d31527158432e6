"""The stability matrix of issue 6 at benchmark size: every case of tests/test_stability.py with
more particles and frames, its outcome, cost and error measures.

    python benchmarks/bench_stability.py [--particles 2000] [--frames 24] [--meshes ../shared/meshes]
                                         [--device cpu] [--cases WORD] [--log results.json]

The cases, the run and the invariant checks are the test module's own (``run_case``), so the
table and the tests cannot disagree about what a case is. Outcomes can differ from the tests':
more particles mean a smaller h, so a case that finishes with 150 particles may need more than
``max_substeps`` substeps with 2000. Prints a markdown table last.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from dataclasses import asdict
from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent / "tests" / "test_stability.py"


def load_matrix():
    """The test module, imported from its file (tests/ is not a package)."""
    spec = importlib.util.spec_from_file_location("test_stability", TESTS)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def short_message(message: str) -> str:
    """The stop message without the advice every cap message ends with."""
    return message.replace(", or raise max_substeps", "").replace("|", "/")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--particles", type=int, default=2000, help="particles per case")
    parser.add_argument("--frames", type=int, default=24, help="frames per case, at 24 fps")
    parser.add_argument("--meshes", type=Path, default=Path(os.environ.get("FLOWTEX_TEST_MESHES", "../shared/meshes")),
                        help="the shared test meshes (for the capsule)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cases", default="", help="run only the cases whose name contains this")
    parser.add_argument("--log", type=Path, default=None, help="write the raw results as JSON here")
    args = parser.parse_args()

    import warp as wp

    wp.config.quiet = True
    matrix = load_matrix()
    rows = {}
    started = time.perf_counter()
    for case in matrix.CASES:
        if args.cases not in case.name:
            continue
        if isinstance(case.mesh, str) and not (args.meshes / case.mesh).is_file():
            print(f"{case.name}: skipped, {args.meshes / case.mesh} not found", flush=True)
            continue
        result = matrix.run_case(case, device=args.device, meshes=args.meshes, particle_count=args.particles,
                                 frames=args.frames)
        rows[case.name] = asdict(result)
        print(f"{case.name}: {result.outcome} after {result.frames} frames, {result.steps} steps, "
              f"{result.seconds:.2f} s", flush=True)
    total = time.perf_counter() - started

    if args.log:
        args.log.write_text(json.dumps({"particles": args.particles, "frames": args.frames, "device": args.device,
                                        "date": time.strftime("%Y-%m-%d"), "cases": rows}, indent=2))
    print(f"\ndevice {args.device}; {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{time.strftime('%Y-%m-%d')}; {args.particles} particles requested, {args.frames} frames at 24 fps; "
          f"{total:.0f} s in all")
    print("\n| case | particles | outcome | steps | wall [s] | max compression | max CFL | KE / E_in | lost "
          "| neighbours dropped | invariants |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        outcome = "finished" if r["outcome"] == "finished" else f"stopped: {short_message(r['message'])}"
        broken = "all hold" if not r["violations"] else f"{len(r['violations'])} broken: {r['violations'][0]}"
        print(f"| {name} | {r['particle_count']} | {outcome} | {r['steps']} | {r['seconds']:.2f} "
              f"| {100 * r['density_error_max']:.1f}% "
              f"| {r['cfl_max']:.2f} | {r['energy_ratio_max']:.2f} | {r['particles_lost']} | {r['neighbors_dropped']} "
              f"| {broken} |")


if __name__ == "__main__":
    main()
