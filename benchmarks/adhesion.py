"""Adhesion and wettability (issue 17, deliverable 2) against their analytic answers, and the pass's cost.

    python benchmarks/adhesion.py [--parts tilt,stripe,cost] [--log FILE]

On the CPU, with the library's own seeding and simulation, it prints three tables:

- ``tilt``: the critical tilt. A drop (60 particles, or 240, in a UV rectangle of the upright
  1-unit plane, drag 15/s) is run for 42 frames at 24 fps under gravity tilted ``alpha`` from
  horizontal; it *runs* when its mean downhill speed at the end is above 1e-6 units/s, and is
  *held* otherwise. A held drop's particles stand to round-off (1e-10 units/s at most, most of
  them 1e-13 and less); the slowest running drop measured here, 0.002 degrees above its critical
  tilt, slides at its terminal speed, 1e-5 units/s. The seeded patch relaxes first; the nearer
  the tilt to the critical one, the less the retention's margin brakes that relaxation and the
  longer it takes to stop (0.004 degrees below it at a = 8 m/s^2, over a second), hence the 42
  frames. The tilt is bisected ten times from 1 degree below to 1 degree above asin(w a / g), the
  documented critical tilt (flowtex/adhesion.py), and the bracket is printed beside it. w < 1 is
  a uniform grey wettability map.
- ``stripe``: a rivulet (120 particles, adhesion 4 m/s^2, drag 8/s) started above a stripe of
  wettability ``low`` between v = 0.4 and 0.5, run for 2 s at g sin(alpha) = ratio x a. Printed:
  the share of particles still above the stripe, on it and past it, and for a held rivulet the
  force balance that holds it. A particle within h/2 above the stripe's edge is held by a (its
  retention) plus a (1 - low) (the wettability difference across it); every other particle on the
  wettable side by a alone; so the whole rivulet of N particles, n of them at the edge, can stand
  while N g sin(alpha) <= N a + n a (1 - low), i.e. (ratio - 1) N <= (1 - low) n; n printed is
  the most particles within h/2 above the edge in any frame. The stripe
  turned 60 degrees from horizontal diverts the rivulet: the mean u it moved, and the control's
  (no map), and the share of particles past the stripe.
- ``cost``: one solver step and the adhesion pass alone (Adhesion.add), each the mean of 200
  repeats on one state after the first frame, with and without a wettability map, for
  ``samples/two_paints.toml`` with adhesion 5 m/s^2 on both fluids, on the gallery's UV sphere
  (64 x 32).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flowtex.particles import seed_particles  # noqa: E402
from flowtex.primitives import plane, uv_sphere  # noqa: E402
from flowtex.scene import Fluid, Scene, Source  # noqa: E402
from flowtex.scene_file import load_scene  # noqa: E402
from flowtex.simulation import Simulation  # noqa: E402
from flowtex.surface import Surface  # noqa: E402

G = 9.81
DROP = Source(kind="uv_rect", rect=(0.45, 0.55, 0.55, 0.65))
RIVULET = Source(kind="uv_rect", rect=(0.47, 0.52, 0.53, 0.67))
RIVULET_ADHESION = 4.0  # m/s^2: slopes up to g sin(tilt) = 2.45 a


def tilted(tilt_degrees: float) -> tuple[float, float, float]:
    """Gravity on the upright plane (facing +z) tilted ``tilt_degrees`` from horizontal: downhill is -y."""
    t = math.radians(tilt_degrees)
    return 0.0, -G * math.sin(t), -G * math.cos(t)


def run_on_plane(scene: Scene, frames: int, divisions: int) -> tuple[Simulation, list[np.ndarray]]:
    """The scene run on the upright 1-unit plane, and its particles' UVs after each frame."""
    surface = Surface.from_mesh(plane(size=1.0, divisions=divisions), device="cpu")
    particles, state = seed_particles(surface, scene)
    simulation = Simulation(surface, particles, state, scene)
    uvs = []
    for frame in range(1, frames + 1):
        simulation.advance_frame(frame)
        uvs.append(simulation.state.particle_x.numpy()[:, :2] + 0.5)
    return simulation, uvs


def uniform_map(path: Path, grey: int) -> float:
    """Writes a uniform map of 8-bit ``grey``; its wettability as the library reads it."""
    Image.fromarray(np.full((8, 8), grey, dtype=np.uint8)).save(path)
    return grey / 255.0


def stripe_map(path: Path, low: float, angle_degrees: float = 0.0, size: int = 256) -> None:
    """White, with a stripe of wettability ``low`` between v = 0.4 and 0.5 at u = 0.5, turned
    ``angle_degrees`` from horizontal (falling to the left)."""
    centre = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(centre, 1.0 - centre)
    across = v - math.tan(math.radians(angle_degrees)) * (u - 0.5)
    image = np.where((across > 0.4) & (across < 0.5), low, 1.0)
    Image.fromarray(np.round(image * 255.0).astype(np.uint8)).save(path)


def drop_runs(adhesion: float, tilt: float, count: int, wettability: Path | None) -> bool:
    scene = Scene(fluids=[Fluid(name="drop", adhesion=adhesion, drag=15.0, source=DROP)], particle_count=count,
                  gravity=tilted(tilt), wettability=wettability)
    simulation, _ = run_on_plane(scene, frames=42, divisions=8)
    v = simulation.state.particle_v.numpy()
    return -v[:, 1].mean() > 1e-6


def critical_tilts(folder: Path) -> list[dict]:
    rows = []
    for adhesion, grey, count in [(2.0, 255, 60), (4.0, 255, 60), (6.0, 255, 60), (6.0, 255, 240), (8.0, 255, 60),
                                  (8.0, 128, 60), (12.0, 128, 60)]:
        wettability = None if grey == 255 else folder / f"grey{grey}.png"
        w = 1.0 if wettability is None else uniform_map(wettability, grey)
        formula = math.degrees(math.asin(w * adhesion / G))
        held, runs = formula - 1.0, formula + 1.0
        assert not drop_runs(adhesion, held, count, wettability) and drop_runs(adhesion, runs, count, wettability)
        for _ in range(10):
            middle = 0.5 * (held + runs)
            if drop_runs(adhesion, middle, count, wettability):
                runs = middle
            else:
                held = middle
        rows.append({"adhesion": adhesion, "w": w, "particles": count, "formula_deg": formula,
                     "held_deg": held, "runs_deg": runs, "error_deg": 0.5 * (held + runs) - formula})
    return rows


def rivulet(wettability: Path | None, ratio: float) -> tuple[list[np.ndarray], float]:
    """UVs of the rivulet after each frame of 2 s at g sin(tilt) = ratio x 4 m/s^2, and h [units = UV]."""
    tilt = math.degrees(math.asin(ratio * RIVULET_ADHESION / G))
    scene = Scene(fluids=[Fluid(name="rivulet", adhesion=RIVULET_ADHESION, drag=8.0, source=RIVULET)], particle_count=120,
                  gravity=tilted(tilt), wettability=wettability)
    simulation, uvs = run_on_plane(scene, frames=48, divisions=16)
    return uvs, simulation.particles.smoothing_length


def stripes(folder: Path) -> tuple[list[dict], list[dict]]:
    held_rows = []
    for low in (0.0, 0.5):
        stripe_map(folder / f"stripe{low}.png", low)
        for ratio in (1.1, 1.2, 1.4, 1.7, 2.0):
            uvs, h = rivulet(folder / f"stripe{low}.png", ratio)
            uv = uvs[-1]
            above = uv[:, 1] > 0.5
            # the most particles the edge held at once
            n = max(int(((frame[:, 1] > 0.5) & (frame[:, 1] < 0.5 + 0.5 * h)).sum()) for frame in uvs)
            held_rows.append({"low": low, "ratio": ratio, "above": float(above.mean()),
                              "on": float(((uv[:, 1] >= 0.4) & ~above).mean()), "past": float((uv[:, 1] < 0.4).mean()),
                              "particles": len(uv), "at_edge": n, "drive_excess": (ratio - 1.0) * len(uv),
                              "edge_hold": (1.0 - low) * n})
    diverted_rows = []
    stripe_map(folder / "oblique.png", 0.0, angle_degrees=60.0)
    for ratio in (1.2, 1.4, 1.7):
        uv = rivulet(folder / "oblique.png", ratio)[0][-1]
        free = rivulet(None, ratio)[0][-1]
        across = uv[:, 1] - math.tan(math.radians(60.0)) * (uv[:, 0] - 0.5)
        diverted_rows.append({"ratio": ratio, "du": float(uv[:, 0].mean() - 0.5), "du_control": float(free[:, 0].mean() - 0.5),
                              "dv": float(uv[:, 1].mean() - 0.595), "dv_control": float(free[:, 1].mean() - 0.595),
                              "past": float((across < 0.4).mean())})
    return held_rows, diverted_rows


def time_mean(call, repeats: int = 200) -> float:
    call()
    start = time.perf_counter()
    for _ in range(repeats):
        call()
    wp.synchronize_device("cpu")
    return (time.perf_counter() - start) / repeats


def costs(folder: Path) -> list[dict]:
    stripe_map(folder / "sphere_stripe.png", 0.2)
    base = load_scene(REPO / "samples" / "two_paints.toml")
    rows = []
    for count in (4000, 20000):
        for wettability in (None, folder / "sphere_stripe.png"):
            fluids = [dataclasses.replace(fluid, adhesion=5.0) for fluid in base.fluids]
            scene = dataclasses.replace(base, fluids=fluids, particle_count=count, wettability=wettability)
            surface = Surface.from_mesh(uv_sphere(segments=64, rings=32), device="cpu")
            particles, state = seed_particles(surface, scene)
            simulation = Simulation(surface, particles, state, scene)
            simulation.advance_frame(1)
            solver, control = simulation.solver, simulation.control
            control.dt.fill_(simulation.stable_dt()[0])
            [adhesion] = [force for force in solver.surface_forces if force.name == "adhesion"]
            scratch = wp.clone(solver.particle_accel)
            step = time_mean(lambda: solver.step(simulation.state, simulation.next_state, control))
            alone = time_mean(lambda: adhesion.add(solver, simulation.state, scratch, control))
            rows.append({"particles": particles.particle_count, "map": wettability is not None,
                         "step_us": step * 1e6, "adhesion_us": alone * 1e6})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="tilt,stripe,cost")
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    parts = args.parts.split(",")
    found = {"machine": f"{platform.processor() or platform.machine()}, CPU", "date": time.strftime("%Y-%m-%d")}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        if "tilt" in parts:
            found["tilt"] = critical_tilts(folder)
            print("\n| adhesion [m/s²] | w | particles | asin(w a / g) [°] | measured: held at / runs at [°] | error [°] |")
            print("|---|---|---|---|---|---|")
            for r in found["tilt"]:
                print(f"| {r['adhesion']:g} | {r['w']:.3f} | {r['particles']} | {r['formula_deg']:.3f} | "
                      f"{r['held_deg']:.3f} / {r['runs_deg']:.3f} | {r['error_deg']:+.3f} |")
        if "stripe" in parts:
            found["stripe"], found["diverted"] = stripes(folder)
            print("\n| stripe w | g sin(tilt) / a | above / on / past the stripe after 2 s | N | n, most at the edge | (ratio - 1) N | (1 - w) n |")
            print("|---|---|---|---|---|---|---|")
            for r in found["stripe"]:
                print(f"| {r['low']:g} | {r['ratio']:g} | {r['above']:.2f} / {r['on']:.2f} / {r['past']:.2f} | "
                      f"{r['particles']} | {r['at_edge']} | {r['drive_excess']:.1f} | {r['edge_hold']:.1f} |")
            print("\n| g sin(tilt) / a | stripe at 60°: mean du / dv, share past it | no map: mean du / dv |")
            print("|---|---|---|")
            for r in found["diverted"]:
                print(f"| {r['ratio']:g} | {r['du']:+.3f} / {r['dv']:+.3f}, {r['past']:.2f} | "
                      f"{r['du_control']:+.3f} / {r['dv_control']:+.3f} |")
        if "cost" in parts:
            found["cost"] = costs(folder)
            print("\n| particles | map | solver step [µs] | adhesion pass [µs] | share |")
            print("|---|---|---|---|---|")
            for r in found["cost"]:
                print(f"| {r['particles']} | {'stripe' if r['map'] else 'none'} | {r['step_us']:.0f} | "
                      f"{r['adhesion_us']:.0f} | {r['adhesion_us'] / r['step_us']:.1%} |")
    if args.log:
        args.log.write_text(json.dumps(found, indent=2))


if __name__ == "__main__":
    main()
