"""Largest speed of fluid collapsing against walls, over the speed its released potential energy
allows (docs/ACCURACY.md, "Walls: boundary samples").

Cases: a column of paint 0.15 wide and 0.5 high at rest in the bottom-left corner of the upright
unit plane (open borders), the same column in a corner of two box obstacles, and paint running
down the sides of the open box cube_no_bottom.obj onto its rim (needs FLOWTEX_TEST_MESHES). Each
runs with the default drag (15/s) and frictionless (drag 0), on slip and no-slip walls. Printed
per run: the largest speed over sqrt(2 g dh) in any frame (dh: the highest particle's start above
the lowest point it can reach), its frame, the largest kinetic energy over the potential
energy released so far, and the largest rise of the total energy (kinetic, gravity's and
compression, flowtex.walls.total_energy) since the start over the potential energy released
(0 or less where nothing makes energy, up to the time step's error).

    PYTHONPATH=. python3 benchmarks/wall_speed.py [--frames 36] [--drag 15 0] [--walls slip no_slip none]
        [--cases border obstacle cube]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from flowtex.particles import particles_at, seed_particles
from flowtex.primitives import plane
from flowtex.scene import Fluid, Obstacle, Scene, Source
from flowtex.simulation import Simulation
from flowtex.surface import Surface
from flowtex.validation import _locate_on_rectangle
from flowtex.walls import total_energy

SPACING = 0.0125
CORNERS = {"border": ((-0.5, -0.5), []),
           "obstacle": ((-0.3, -0.2), [Obstacle(kind="box", lower=(-1, -1, -1), upper=(-0.3, 1, 1)),
                                      Obstacle(kind="box", lower=(-1, -1, -1), upper=(1, -0.2, 1))])}


def column(case: str, drag: float, wall: str, frames: int) -> tuple[Simulation, float]:
    """The column in its corner, and the corner's floor [simulation units]."""
    corner, obstacles = CORNERS[case]
    rows, columns = int(0.5 / (SPACING * np.sqrt(0.75))), int(0.15 / SPACING)
    j, i = np.meshgrid(np.arange(rows), np.arange(columns), indexing="ij")
    xy = np.stack([(i + 0.5 + 0.5 * (j % 2)) * SPACING, (j + 0.5) * np.sqrt(0.75) * SPACING], -1).reshape(-1, 2)
    xy += corner
    surface = Surface.from_mesh(plane(1.0, 32), device="cpu")
    face, bary = _locate_on_rectangle(1.0, 1.0, 32, 32, xy)
    scene = Scene(fluids=[Fluid(drag=drag)], obstacles=obstacles, particle_count=len(xy), frames=frames, wall=wall)
    particles, state = particles_at(surface, scene, face, bary, np.zeros(len(xy), np.int32), SPACING)
    return Simulation(surface, particles, state, scene), corner[1] / surface.stats.length_unit


def open_box(drag: float, wall: str, frames: int) -> tuple[Simulation, float]:
    """Paint on the open box's side, and its rim's height [simulation units]."""
    from flowtex.mesh_io import load_mesh

    surface = Surface.from_mesh(load_mesh(Path(os.environ["FLOWTEX_TEST_MESHES"]) / "cube_no_bottom.obj"), device="cpu")
    scene = Scene(fluids=[Fluid(drag=drag, source=Source(kind="sphere", center=(1.0, 0.5, 0.0), radius=0.5))],
                  particle_count=300, frames=frames, wall=wall)
    particles, state = seed_particles(surface, scene)
    return Simulation(surface, particles, state, scene), float(surface.host_points[:, 1].min())


def measure(simulation: Simulation, floor: float, frames: int) -> dict:
    g = float(np.linalg.norm(simulation.gravity_world))
    y0 = simulation.state.particle_x.numpy()[:, 1].copy()
    bound = np.sqrt(2.0 * g * (y0.max() - floor))
    ratios, energy, totals = [], [], []
    # a step of no time evaluates the start's densities, whose compression the total counts
    simulation.solver.step(simulation.state, simulation.next_state, simulation.control)
    total_start = total_energy(simulation)
    start = time.perf_counter()
    for frame in range(frames):
        simulation.advance_frame(frame)
        v = simulation.state.particle_v.numpy()
        released = g * np.sum(y0 - simulation.state.particle_x.numpy()[:, 1])
        ratios.append(np.linalg.norm(v, axis=1).max() / bound)
        energy.append(0.5 * np.sum(v * v) / released if released > 0 else 0.0)
        totals.append(total_energy(simulation))
    released_most = max(total_start["potential"] - e["potential"] for e in totals)
    rise = max(e["total"] - total_start["total"] for e in totals) / released_most
    return {"max_speed_ratio": max(ratios), "frame": int(np.argmax(ratios)), "energy_ratio": max(energy[2:]),
            "energy_rise": rise, "steps": simulation.stats.steps, "seconds": time.perf_counter() - start}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=36)
    parser.add_argument("--drag", type=float, nargs="+", default=[15.0, 0.0])
    parser.add_argument("--walls", nargs="+", default=["slip", "no_slip"])
    parser.add_argument("--cases", nargs="+", default=["border", "obstacle", "cube"])
    args = parser.parse_args()
    print("| case | drag [1/s] | wall | max speed / sqrt(2 g dh) | frame | max KE / released PE (from frame 2) "
          "| max total energy rise / released PE | steps | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for case in args.cases:
        for drag in args.drag:
            for wall in args.walls:
                simulation, floor = open_box(drag, wall, args.frames) if case == "cube" else \
                    column(case, drag, wall, args.frames)
                r = measure(simulation, floor, args.frames)
                print(f"| {case} | {drag:g} | {wall} | {r['max_speed_ratio']:.2f} | {r['frame']} | "
                      f"{r['energy_ratio']:.2f} | {r['energy_rise']:+.3f} | {r['steps']} | {r['seconds']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
