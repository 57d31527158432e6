"""The field solver's error at UV seams, with and without the seam fold (docs/ACCURACY.md, "The
field solver at seams").

    python benchmarks/field_seams.py [--device cpu|cuda] [--meshes ../shared/meshes] [--quick] [--log FILE.json]

Particles of one viscous fluid cover each mesh at rest spacing with random tangent velocities
(``flowtex.validation.stirred_fluid``); ``flowtex.validation.field_seam_errors`` compares the
field solver's density, pressure force and viscous force with the neighbour solver's exact
pairwise sums on the particles within h/2 of a seam of the field solver's parameterisation
("near") and on those more than 1.5 h from every seam ("far"). Meshes: spot on its own UVs (13
charts) and on the solver's atlas, when the shared meshes are there; a UV sphere (32 x 16) on its
own UVs (one chart, the meridian a seam inside it, the poles at a point per fan triangle) away
from the poles and at them, and on the solver's atlas; the corner of the torus primitive's two
seams, on its UVs and on the atlas. Prints the table last; --log writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import warp as wp

from flowtex.primitives import torus, uv_sphere
from flowtex.scene import Source
from flowtex.validation import field_seam_errors, stirred_fluid

EVERYWHERE = Source(kind="sphere", center=(0.0, 0.0, 0.0), radius=100.0)


@dataclass(frozen=True)
class Setup:
    """One line of the study: a mesh, its particles, the solver's UVs, and which particles count."""

    mesh: str
    make_mesh: Callable[[], object]
    particle_count: int
    parameterisation: str
    region: str = "all"
    # picks the particles measured from their positions (N, 3) and the smoothing length, in mesh
    # units; None: all of them
    select: Callable[[np.ndarray, float], np.ndarray] | None = None


def away_from_poles(x: np.ndarray, h: float) -> np.ndarray:
    """|y| < 0.7 on the unit sphere, below 44 degrees latitude (the tests' band)."""
    return np.abs(x[:, 1]) < 0.7


def polar(x: np.ndarray, h: float) -> np.ndarray:
    """Above 70 degrees latitude on the unit sphere (Y up)."""
    return np.abs(x[:, 1]) > np.sin(np.radians(70.0))


def torus_corner(x: np.ndarray, h: float) -> np.ndarray:
    """Within h of the point where the torus primitive's two seams cross, (R + r, 0, 0)."""
    return np.linalg.norm(x - np.array([1.4, 0.0, 0.0]), axis=1) < h


def setups(meshes: Path) -> list[Setup]:
    from flowtex.mesh_io import load_mesh

    spot = meshes / "spot_triangulated.obj"
    lines = []
    if spot.exists():
        lines += [Setup("spot", lambda: load_mesh(spot), 2500, p) for p in ("bake", "atlas")]
    else:
        print(f"no {spot}: spot left out (--meshes)", file=sys.stderr)
    lines += [
        Setup("uv_sphere 32x16", sphere, 845, "bake", "|y| < 0.7", away_from_poles),
        Setup("uv_sphere 32x16", sphere, 845, "bake", "poles (> 70 deg)", polar),
        Setup("uv_sphere 32x16", sphere, 845, "atlas"),
        Setup("torus 40x16", ring, 1500, "bake", "seam corner", torus_corner),
        Setup("torus 40x16", ring, 1500, "atlas", "seam corner", torus_corner),
    ]
    return lines


def sphere():
    return uv_sphere(segments=32, rings=16)


def ring():
    return torus(1.0, 0.4, 40, 16)


def measure(setup: Setup, resolutions: tuple[int, ...], device) -> list[dict]:
    """The setup's errors at every resolution with the fold, and at the first without."""
    surface, particles, state = stirred_fluid(setup.make_mesh(), setup.particle_count, EVERYWHERE, device=device)
    x = state.particle_x.numpy().astype(np.float64) * surface.stats.length_unit
    h = float(particles.smoothing_length * surface.stats.length_unit)
    where = setup.select(x, h) if setup.select is not None else None
    rows = []
    for fold, resolution in [(False, resolutions[0])] + [(True, r) for r in resolutions]:
        errors = field_seam_errors(surface, particles, state, resolution, where=where, fold_seams=fold,
                                   parameterisation=setup.parameterisation)
        rows.append({"mesh": setup.mesh, "uvs": setup.parameterisation, "region": setup.region, "fold": fold,
                     "field_resolution": resolution, "particles": particles.particle_count,
                     "smoothing_length": h, **errors})
    return rows


def percent(row: dict, name: str) -> str:
    values = (row.get(f"{name}_{side}") for side in ("measured", "near", "far"))
    return " / ".join("-" if v is None else f"{100 * v:.2f}%" for v in values)


def format_table(rows: list[dict]) -> str:
    lines = ["| mesh | UVs (charts) | particles measured | fold | field | kernel [texels] "
             "| measured / near / far particles | density measured / near / far | pressure measured / near / far "
             "| viscous measured / near / far | folds per particle |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['uvs']} ({r['charts']}) | {r['region']} | {'yes' if r['fold'] else 'no'} "
                     f"| {r['field_resolution']}^2 | {r['kernel_texels']:.1f} "
                     f"| {r['measured_particles']} / {r['near_particles']} / {r['far_particles']} "
                     f"| {percent(r, 'density')} | {percent(r, 'pressure')} | {percent(r, 'viscous')} "
                     f"| {r['folds_per_particle']:.2f} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--device", default="cpu", help="Warp device")
    parser.add_argument("--meshes", type=Path, default=Path(os.environ.get("FLOWTEX_TEST_MESHES", "../shared/meshes")),
                        help="the shared test meshes (for spot)")
    parser.add_argument("--quick", action="store_true", help="256^2 fields only")
    parser.add_argument("--log", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for setup in setups(args.meshes):
        resolutions = (256,) if args.quick else ((256, 512, 1024) if setup.mesh == "spot" else (128, 256, 512))
        rows += measure(setup, resolutions, args.device)
        print(f"{setup.mesh}, {setup.parameterisation}, {setup.region}: done", file=sys.stderr)
    if args.log:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        args.log.write_text(json.dumps({"device": args.device, "rows": rows}, indent=2) + "\n", encoding="utf-8")
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
