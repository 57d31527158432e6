"""Where the baker's time goes in a real bake on the CPU (issue 17): each kernel of its gather.

    python benchmarks/profile_bake.py [--scene samples/two_paints.toml] [--mesh spot_triangulated.obj]
                                      [--frames 24] [--log FILE]

Simulates the scene's first frames on the CPU and keeps each frame's state, then bakes them in
order (gather and compose, as a bake does) with every launch timed (a CPU launch returns when its
kernel is done). Prints, per kernel, its time and launches over frames 2 onwards (the first
frame sees no motion), and the gather's whole time; with several frames' trails swept the
trail's share shows (its slices a launch: ``Baker.slices_at_once``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time
from pathlib import Path

import warp as wp

REPO = Path(__file__).resolve().parent.parent


def profile(scene_path: Path, mesh_path: Path, frames: int) -> dict:
    from flowtex.baker import Baker
    from flowtex.mesh_io import load_mesh
    from flowtex.particles import seed_particles
    from flowtex.scene_file import load_scene
    from flowtex.simulation import Simulation
    from flowtex.surface import Surface
    from flowtex.texels import build_bake_texel_map

    scene = load_scene(scene_path)
    mesh = load_mesh(mesh_path)
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    states = []
    for frame in range(1, frames + 1):
        if frame > 1:
            simulation.advance_frame(frame)
        states.append(simulation.state.clone())
    baker = Baker(surface, particles, build_bake_texel_map(mesh, scene.resolution, device="cpu"), scene, mesh)
    seconds: dict[str, float] = collections.defaultdict(float)
    launches: dict[str, int] = collections.defaultdict(int)
    launch = wp.launch
    timing = False  # (frames 2 onwards)

    def timed_launch(kernel, *args, **keys):
        started = time.perf_counter()
        launch(kernel, *args, **keys)
        if timing:
            seconds[kernel.key] += time.perf_counter() - started
            launches[kernel.key] += 1

    wp.launch = timed_launch
    gather_s = 0.0
    try:
        for frame, frame_state in enumerate(states, start=1):
            timing = frame > 1
            started = time.perf_counter()
            baker.gather(frame_state)
            if timing:
                gather_s += time.perf_counter() - started
            baker.compose()
    finally:
        wp.launch = launch
    return {"scene": scene_path.name, "mesh": mesh_path.name, "frames": frames, "particles": particles.particle_count,
            "texels_covered": baker.texel_count, "slices_at_once": getattr(baker, "slices_at_once", 1),
            "gather_s": gather_s,
            "kernels": sorted(([k, seconds[k], launches[k]] for k in seconds), key=lambda row: -row[1])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, default=REPO / "samples" / "two_paints.toml")
    parser.add_argument("--mesh", type=Path, default=Path(os.environ.get("FLOWTEX_TEST_MESHES", "/work/shared/meshes"))
                        / "spot_triangulated.obj")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--log", type=Path, help="raw results (JSON)")
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    found = profile(args.scene, args.mesh, args.frames)
    print(f"\n{found['scene']} on {found['mesh']}: {found['particles']} particles, {found['texels_covered']} texels, "
          f"{found['slices_at_once']} trail slices a launch; frames 2-{found['frames']}: gather {found['gather_s']:.3f} s")
    for name, total, count in found["kernels"]:
        print(f"  {name:32s} {total:8.3f} s  {count:5d} launches  {1e3 * total / count:9.3f} ms each")
    if args.log:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        args.log.write_text(json.dumps(found, indent=1))


if __name__ == "__main__":
    main()
