"""The bake's report (``report.json``): what was baked, with what, how long it took, and every
error indicator of the run in one place. :func:`flowtex.bake.bake` fills it in as the bake goes
and writes it even when the bake fails."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from flowtex.images import write_atomically
from flowtex.particles import requested_counts

# solver diagnostics that are error indicators rather than step statistics
SOLVER_ERROR_KEYS = ("neighbor_overflow", "field_vs_pairwise_error", "field_vs_pairwise_force_error",
                     "field_kernel_texels")


def flowtex_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("flowtex")
    except PackageNotFoundError:
        return "unknown"


def describe(mesh, surface, particles, scene, simulation, baker) -> dict:
    fluid = particles.host_fluid
    # the simulation runs in the surface's units; the report speaks the mesh's
    unit = surface.stats.length_unit
    return {
        "mesh": {"source": str(mesh.source.absolute()) if mesh.source.is_file() else str(mesh.source), "parts": list(mesh.part_names), "uvs_generated": mesh.uvs_generated,
                 "notes": list(mesh.notes), **surface.stats.in_mesh_units()},
        "scene": {"frames": scene.frames, "fps": scene.fps, "resolution": scene.resolution, "maps": list(scene.maps),
                  "seed": scene.seed, "solver": scene.solver, "gravity": list(scene.gravity),
                  "rotation": scene.rotation.__dict__ if scene.rotation else None,
                  "obstacles": len(scene.obstacles), "meters_per_unit": particles.meters_per_simulation_unit / unit},
        "particles": {
            "units": "mesh units: spacing, smoothing_length [mesh units], sound_speed [mesh units/s], "
                     "stiffness_k [(mesh units/s)^2], viscosity [mesh units^2/s], drag [1/s]; "
                     "scene.meters_per_unit metres per mesh unit",
            "count": particles.particle_count,
            "requested": int(requested_counts(scene).sum()),
            "spacing": particles.spacing * unit,
            "smoothing_length": particles.smoothing_length * unit,
            "fluids": [
                {"name": f.name, "count": int(fluid.count[i]), "mass": float(fluid.mass[i] * unit**2),
                 "rest_density": float(fluid.rest_density[i]), "stiffness_k": float(fluid.stiffness[i] * unit**2),
                 "sound_speed": float(np.sqrt(fluid.stiffness[i]) * unit),
                 "viscosity": float(fluid.viscosity[i] * unit**2), "drag": float(fluid.drag[i])}
                for i, f in enumerate(scene.fluids)
            ],
        },
        "passes": simulation.passes + ["bake:" + name for name in baker.passes],
        "maps": baker.describe_maps(),
        "texels_covered": baker.texel_count,
    }


def measurements(simulation, baker) -> dict:
    """The report's step statistics, every error indicator of the run in one place, and the
    warnings of the bounds the run broke (each also said on stderr when it broke)."""
    stats = simulation.stats
    steps = stats.as_dict()
    steps["dt_mean"] = simulation.time / stats.steps if stats.steps else None
    steps["simulated_time_s"] = simulation.time
    errors = {
        "density_compression_mean": stats.density_error_mean,
        "density_compression_max": stats.density_error_max,
        "particles_lost": stats.lost_particles,
        "cfl_max": stats.cfl_max,
        # measured on the baked maps, so it sees what the textures lose, not just particle counts
        "dye_conservation": baker.dye_conservation(),
        # against what gravity and the start's compression can have given the fluid (flowtex.indicators)
        **simulation.bounds.errors(),
    }
    if simulation.drips is not None:
        steps["drips"] = simulation.drips.counts(simulation.state)
    if simulation.film is not None:
        # where the poured volume went; relative_error is the accounting's round-off
        errors["volume_balance"] = simulation.film.volume_balance(simulation.state)
    # each solver adds what it can say about itself (list builds, dropped neighbours, ...)
    for key, value in simulation.solver.diagnostics().items():
        (errors if key in SOLVER_ERROR_KEYS else steps)[key] = value
    warnings = [w for w in [steps.get("field_resolution_warning")] if w] + simulation.bounds.warnings()
    return {"steps": steps, "errors": errors, "warnings": warnings}


def write_report(out_dir: Path, report: dict) -> None:
    text = json.dumps(report, indent=2, default=str)
    write_atomically(out_dir / "report.json", lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
