"""The default bake of spot with two or more versions of flowtex, interleaved, on this machine.

    python benchmarks/compare_default_bake.py OLD_TREE NEW_TREE [--rounds 5] [--meshes ../shared/meshes]
                                              [--device cpu] [--log results.json]

Each tree is a folder holding a ``flowtex`` package (a checkout, or ``git archive REV flowtex |
tar -x -C DIR``). Every round runs ``flowtex bake spot_triangulated.obj -q`` once with each tree,
in turn, so load from elsewhere on the machine falls on all of them alike. The Warp kernel cache
is warmed by one bake of each tree first and shared by the rounds (warm starts). Prints each
round and a table of medians last.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from bench_bake import cli_bake


def bake_with(tree: Path, mesh: Path, out: Path, device: str) -> dict:
    # started outside the repository, so that the tree on PYTHONPATH is the flowtex imported
    run = cli_bake(mesh, out, device, cwd=out.parent, PYTHONPATH=str(tree.resolve()))
    return {"process": run["process_wall"], "bake()": run["wall"], "simulate": run.get("simulate", 0.0),
            "bake thread": run.get("bake", 0.0), "steps": run["steps"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", type=Path, nargs="+", help="folders holding a flowtex package")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--meshes", type=Path, default=Path(os.environ.get("FLOWTEX_TEST_MESHES", "../shared/meshes")))
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    mesh = (args.meshes / "spot_triangulated.obj").resolve()
    runs: dict[str, list[dict]] = {str(tree): [] for tree in args.trees}
    with tempfile.TemporaryDirectory(prefix="flowtex_compare_") as tmp:
        tmp = Path(tmp)
        for k, tree in enumerate(args.trees):
            bake_with(tree, mesh, tmp / f"warm{k}", args.device)
        for round_ in range(1, args.rounds + 1):
            for k, tree in enumerate(args.trees):
                run = bake_with(tree, mesh, tmp / f"r{round_}_{k}", args.device)
                runs[str(tree)].append(run)
                print(f"round {round_} {tree}: " + ", ".join(f"{key} {value:.2f}" if isinstance(value, float)
                                                             else f"{key} {value}" for key, value in run.items()),
                      flush=True)
    if args.log:
        args.log.write_text(json.dumps(runs, indent=2))
    keys = ["process", "bake()", "simulate", "bake thread"]
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, device {args.device}; "
          f"{time.strftime('%Y-%m-%d')}; medians of {args.rounds} interleaved rounds, warm")
    print("\n| code | " + " | ".join(f"{k} [s]" for k in keys) + " | steps |")
    print("|---|" + "---|" * (len(keys) + 1))
    for tree, tree_runs in runs.items():
        medians = [statistics.median(r[k] for r in tree_runs) for k in keys]
        print(f"| {tree} | " + " | ".join(f"{m:.2f}" for m in medians) + f" | {tree_runs[0]['steps']} |")


if __name__ == "__main__":
    main()
