"""Warp's own SPH example, timed a step at given particle counts: the baseline issue 22 asks for.

    python benchmarks/warp_example_sph.py [--device cuda] [--counts 31000,1000000] [--repeats 20]

``warp.examples.core.example_sph`` is 3D SPH in a box (hash-grid build, density, pressure and
viscosity, bounds, kick, drift) with its particle count set by its smoothing length: its box holds
32000 / h^3 particles, so h = (32000 / n)^(1/3) gives n. The example is used as shipped with Warp;
only its smoothing length is overridden (its constructor assigns 0.8, which the subclass ignores),
so its mass, time step and kernel constants follow from h as the example derives them. One
substep is timed: the example's frame (``step``) runs ``32 / h`` substeps, timed with the device
synchronised, and the median over ``--repeats`` frames after a warm-up frame is divided by them.
Prints a table last; ``--log`` writes the raw figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import warp as wp
from warp.examples.core.example_sph import Example


def sized_example(count: int) -> Example:
    """Warp's example with its smoothing length set so its box holds about ``count`` particles."""

    class SizedExample(Example):
        @property
        def smoothing_length(self):
            return (32000.0 / count) ** (1.0 / 3.0)

        @smoothing_length.setter
        def smoothing_length(self, _ignored):
            pass

    return SizedExample(stage_path=None)


def time_substep(count: int, repeats: int) -> dict:
    example = sized_example(count)
    example.step()
    wp.synchronize()
    frames = []
    for _ in range(repeats):
        start = time.perf_counter()
        example.step()
        wp.synchronize()
        frames.append(time.perf_counter() - start)
    substeps = example.sim_step_to_frame_ratio
    return {"particles": example.n, "substeps_per_frame": substeps,
            "substep_ms": 1e3 * statistics.median(frames) / substeps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--counts", default="31000,1000000")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    wp.config.quiet = True
    rows = []
    with wp.ScopedDevice(args.device):
        for count in (int(c) for c in args.counts.split(",")):
            rows.append(time_substep(count, args.repeats))
    device = wp.get_device(args.device)
    if args.log:
        args.log.write_text(json.dumps({"device": device.name, "rows": rows}, indent=1))
    print(f"Warp example_sph on {device.name}: one substep (grid build, density, forces, bounds, kick, drift)")
    print("| particles | substep [ms] | particle-steps/s |")
    print("|---|---|---|")
    for row in rows:
        print(f"| {row['particles']} | {row['substep_ms']:.3f} | {row['particles'] / row['substep_ms'] * 1e3:.3g} |")


if __name__ == "__main__":
    main()
