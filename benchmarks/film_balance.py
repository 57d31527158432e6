"""The film pass (flowtex/film.py) on three meshes: its volume balance and its cost per step.

Paint that lays a film (deposit_rate), soaks into the right half of UV (absorbency) and dries
(drying_time) is poured on a plane, a UV sphere and Spot; after each run the table gives where
the poured volume is and the balance's relative error, and the film pass's time per step next
to the whole step's (CPU unless --device says otherwise).

    FLOWTEX_TEST_MESHES=/work/shared/meshes python benchmarks/film_balance.py [--particles 1000]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp
from PIL import Image

from flowtex.mesh_io import load_mesh
from flowtex.particles import seed_particles
from flowtex.primitives import plane, uv_sphere
from flowtex.scene import Fluid, Scene
from flowtex.simulation import Simulation
from flowtex.surface import Surface


def meshes():
    yield "plane", plane(size=1.0, divisions=16)
    yield "sphere", uv_sphere(radius=0.5)
    folder = os.environ.get("FLOWTEX_TEST_MESHES")
    if folder:
        yield "spot", load_mesh(Path(folder) / "spot_triangulated.obj")


def seconds_per_launch(run, device, repeats: int = 50) -> float:
    run()
    wp.synchronize_device(device)
    start = time.perf_counter()
    for _ in range(repeats):
        run()
    wp.synchronize_device(device)
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=512)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp())
    porous = np.zeros((256, 256), dtype=np.uint8)
    porous[:, 128:] = 255
    Image.fromarray(porous).save(folder / "absorbency.png")
    print(f"{'mesh':8} {'particles':>9} {'steps':>6} {'residue':>8} {'absorbed':>8} {'moving':>8} {'settled':>7} "
          f"{'rel. error':>10} {'film ms/step':>12} {'step ms':>8}")
    for name, mesh in meshes():
        scene = Scene(fluids=[Fluid(name="paint", deposit_rate=2e-5, drying_time=0.8)], particle_count=args.particles,
                      frames=args.frames, resolution=args.resolution, absorbency=folder / "absorbency.png",
                      absorption_rate=2e-4)
        surface = Surface.from_mesh(mesh, device=args.device)
        particles, state = seed_particles(surface, scene)
        simulation = Simulation(surface, particles, state, scene)
        start = time.perf_counter()
        for frame in range(2, args.frames + 1):
            simulation.advance_frame(frame)
        wp.synchronize_device(surface.device)
        step_ms = 1e3 * (time.perf_counter() - start) / max(simulation.stats.steps, 1)
        balance = simulation.film.volume_balance(simulation.state)
        poured = balance["poured_m3"]
        # the pass alone, on the last state (what it adds to the texels then is not read again)
        film_ms = 1e3 * seconds_per_launch(
            lambda: simulation.film.step(simulation.state, simulation.next_state, simulation.control), surface.device)
        print(f"{name:8} {particles.particle_count:9d} {simulation.stats.steps:6d} "
              f"{balance['residue_m3'] / poured:8.3f} {balance['absorbed_m3'] / poured:8.3f} "
              f"{balance['moving_m3'] / poured:8.3f} {balance['settled_particles']:7d} "
              f"{balance['relative_error']:10.2e} {film_ms:12.3f} {step_ms:8.2f}")


if __name__ == "__main__":
    main()
