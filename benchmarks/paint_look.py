"""How much a bake looks like paint (issue 17): specks, lattice lanes and dotted trails, per frame.

    python benchmarks/paint_look.py [--frames 24] [--resolution 1024] [--meshes sphere,spot] [--adhesion A]
                                    [--surface-tension S] [--scene FILE|default] [--log FILE]

Bakes ``samples/two_paints.toml`` (or ``--scene``: a scene file, or ``default``, the scene of
``flowtex bake mesh.obj``) on the gallery's UV sphere (64 x 32) and on spot
(``$FLOWTEX_TEST_MESHES/spot_triangulated.obj``, default /work/shared/meshes) on the CPU, frame by
frame in memory (no PNGs), and prints per frame:

- ``speck``: the speck share. A texel is *covered* when it is one of the texel map's own texels
  (not padding) and its colour-map alpha (the fluid's coverage now) is at least 128/255, the
  smoothstep's middle, where the paint's edge shows. Covered texels are joined into connected
  components through their 8 neighbours in the image; a *speck* is a component of fewer than
  256 texels (the area of a 16 x 16 patch). The speck share is the specks' texels over all
  covered texels. A speck cut by a UV seam counts as its pieces.
- ``hole``: the hole share of the colour map. A *hole* is a texel of the texel map's own that is
  not covered and is enclosed by covered texels within its island (its 4-connected component of
  uncovered texels reaches neither the image's border nor a texel off the islands): a pinhole
  or a dry patch inside the sheet. The hole share is the holes' texels over the covered texels.
  (The stain is no reference for it: it keeps where paint has been, so it is solid where the
  sheet has opened since.)
- ``lane``: the lane peak of the stain. Each image row of the stain's alpha within the rows
  the stain reaches is a signal along u; their power spectra (mean removed, Hann window) are
  averaged over the rows, and the lane peak is the largest power at wavelengths of 4 to 64
  texels over the median power of its neighbourhood (a running median over 15 frequencies).
  Regular lanes a fixed spacing apart across a flow that runs along v (the sphere's meridians)
  show as one tall peak at that spacing (``lane_px``); lanes at random places give a few times
  the background at most. On spot the flow is not along v everywhere, so its number is weaker.
- ``gap``: the trail gap share. Every substep's position of every particle that moved during a
  frame is a sample of its path; its texel (nearest to its UV point) is *marked* when the stain's
  alpha there is above 0 one frame later (the last frame's path is then wholly laid down, also
  where a mark follows its particle by up to a smoothing length). The gap share is the unmarked
  samples over all samples.
- ``bead``: the junction bead of the trails. Along a path the stain's colour is read as the share
  s of the particle's own dye between the two fluids' dyes (linear light; s = 1 is its dye, 0 the
  other's), at the same texels one frame later; the bead is the mean, over the paths whose
  largest s is below 0.9 (a saturated stain hides beads), of s at the path's first sample (one
  substep after the junction with the last frame's piece) minus s at its middle sample. A mark
  blended once along a straight run gives 0 but for noise; a double blend where two frames'
  pieces meet gives a positive bead. (Two fluids needed, as in two_paints; 0 with one.)

It runs the library's own seeding, simulation and baker, so it measures whatever the branch does.
The table's last lines give each measure's largest and mean value over the frames.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy.ndimage

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from flowtex.baker import Baker  # noqa: E402
from flowtex.images import srgb_to_linear  # noqa: E402
from flowtex.mesh_io import load_mesh  # noqa: E402
from flowtex.particles import seed_particles  # noqa: E402
from flowtex.primitives import uv_sphere  # noqa: E402
from flowtex.scene import default_scene  # noqa: E402
from flowtex.scene_file import load_scene  # noqa: E402
from flowtex.simulation import Simulation  # noqa: E402
from flowtex.surface import Surface  # noqa: E402
from flowtex.texels import build_texel_map  # noqa: E402

SPECK_TEXELS = 256
COVERED_ALPHA = 128
LANE_WAVELENGTHS = (4.0, 64.0)
LANE_MEDIAN_WINDOW = 15
BEAD_SATURATED = 0.9


def speck_share(alpha: np.ndarray, own_texels: np.ndarray) -> float:
    """Specks' texels over covered texels (see the module's docstring); 0 where nothing is covered."""
    covered = (alpha >= COVERED_ALPHA) & own_texels
    labels, count = scipy.ndimage.label(covered, structure=np.ones((3, 3), dtype=bool))
    if count == 0:
        return 0.0
    sizes = np.bincount(labels.ravel())[1:]
    return float(sizes[sizes < SPECK_TEXELS].sum() / sizes.sum())


def hole_share(alpha: np.ndarray, own_texels: np.ndarray) -> float:
    """Holes' texels over covered texels (see the module's docstring); 0 where nothing is covered."""
    covered = (alpha >= COVERED_ALPHA) & own_texels
    if not covered.any():
        return 0.0
    # texels off the islands are open ground: a gap that reaches them is the sheet's edge, not a hole
    holes = scipy.ndimage.binary_fill_holes(covered) & ~covered & own_texels
    return float(holes.sum() / covered.sum())


def lane_peak(stain_alpha: np.ndarray) -> tuple[float, float]:
    """The stain's lane peak and its wavelength [texels] (see the module's docstring)."""
    rows = stain_alpha[(stain_alpha > 0).mean(axis=1) > 0.5].astype(np.float64)
    if len(rows) == 0:
        return 0.0, 0.0
    width = rows.shape[1]
    rows = (rows - rows.mean(axis=1, keepdims=True)) * np.hanning(width)
    power = (np.abs(np.fft.rfft(rows, axis=1)) ** 2).mean(axis=0)
    frequency = np.arange(len(power))
    background = scipy.ndimage.median_filter(power, LANE_MEDIAN_WINDOW, mode="nearest")
    band = (frequency >= width / LANE_WAVELENGTHS[1]) & (frequency <= width / LANE_WAVELENGTHS[0])
    ratio = np.where(band & (background > 0), power / np.maximum(background, 1e-300), 0.0)
    best = int(np.argmax(ratio))
    return float(ratio[best]), float(width / best) if best else 0.0


def trail_measures(stain: np.ndarray, paths: list[tuple[np.ndarray, np.ndarray]], face_uvs: np.ndarray,
                   particle_fluid: np.ndarray, dyes: np.ndarray) -> tuple[float, float]:
    """Gap share and junction bead of one frame's paths (see the module's docstring).

    Args:
        stain: The stain map one frame after the paths, (H, W, 4) 8-bit sRGB and alpha.
        paths: (face, bary) of every particle after each substep of the frame, in order.
        particle_fluid: Fluid of each particle, (N,).
        dyes: Linear RGB of the two fluids, (2, 3).
    """
    height, width = stain.shape[:2]
    faces = np.stack([face for face, _ in paths])  # (S, N)
    barys = np.stack([bary for _, bary in paths])  # (S, N, 3)
    uv = np.einsum("snk,snkd->snd", barys, face_uvs[faces])
    col = np.clip((uv[..., 0] * width).astype(np.int64), 0, width - 1)
    row = np.clip(((1.0 - uv[..., 1]) * height).astype(np.int64), 0, height - 1)
    moved = np.any((col != col[:1]) | (row != row[:1]), axis=0)
    if not moved.any():
        return 0.0, 0.0
    texels = stain[row[:, moved], col[:, moved]]  # (S, moving particles, 4)
    gap = float(np.mean(texels[..., 3] == 0))
    if len(dyes) < 2:
        return gap, 0.0
    own = dyes[particle_fluid[moved]]
    other = dyes[1 - particle_fluid[moved]]
    across = own - other
    color = srgb_to_linear(texels[..., :3].astype(np.float64) / 255.0)
    share = np.einsum("snd,nd->sn", color - other, across) / np.einsum("nd,nd->n", across, across)
    marked = np.all(texels[..., 3] > 0, axis=0)
    faint = marked & (share.max(axis=0) < BEAD_SATURATED)
    bead = float(np.mean(share[0, faint] - share[len(share) // 2, faint])) if faint.any() else 0.0
    return gap, bead


def measure(name: str, mesh, scene, frames: int) -> list[dict]:
    surface = Surface.from_mesh(mesh, device="cpu")
    particles, state = seed_particles(surface, scene)
    texel_map = build_texel_map(mesh.face_uvs, scene.resolution, device="cpu")
    simulation = Simulation(surface, particles, state, scene)
    baker = Baker(surface, particles, texel_map, scene, mesh)
    width = height = scene.resolution
    own = np.zeros(width * height, dtype=bool)
    own[texel_map.covered.numpy()] = True
    own = own.reshape(height, width)
    face_uvs = mesh.face_uvs.astype(np.float64)
    paths: list[tuple[np.ndarray, np.ndarray]] = []
    step = simulation._step

    def recording_step():
        step()
        paths.append((simulation.next_state.particle_face.numpy().copy(),
                      simulation.next_state.particle_bary.numpy().astype(np.float64)))

    simulation._step = recording_step
    particle_fluid = particles.particle_fluid.numpy()
    dyes = srgb_to_linear(np.asarray(scene.fluid_colors(), dtype=np.float64))
    rows = []
    last_paths: list[tuple[np.ndarray, np.ndarray]] = []
    for frame in range(1, frames + 1):
        started = time.perf_counter()
        if frame > 1:
            last_paths, paths[:] = list(paths), []
            simulation.advance_frame(frame)
        images = baker.bake(simulation.state)
        alpha = images["color"][..., 3]
        lane, lane_px = lane_peak(images["stain"][..., 3].astype(np.float64) / 255.0)
        gap, bead = trail_measures(images["stain"], last_paths, face_uvs, particle_fluid, dyes) \
            if last_paths else (0.0, 0.0)
        rows.append({"mesh": name, "frame": frame, "speck": speck_share(alpha, own), "hole": hole_share(alpha, own),
                     "lane": lane, "lane_px": lane_px,
                     "gap": gap, "bead": bead, "seconds": time.perf_counter() - started})
        r = rows[-1]
        print(f"{name:6s} {frame:5d} {r['speck']:7.3f} {r['hole']:7.3f} {r['lane']:6.1f} {r['lane_px']:7.1f} {r['gap']:7.4f} "
              f"{r['bead']:7.3f} {r['seconds']:6.1f}", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=1024)
    parser.add_argument("--meshes", default="sphere,spot")
    parser.add_argument("--adhesion", type=float, help="every fluid's adhesion [m/s^2] (default: the scene's); "
                        "20 keeps all the fluid on the surface (no drips)")
    parser.add_argument("--surface-tension", type=float, help="every fluid's surface_tension [N] (default: the "
                        "scene's)")
    parser.add_argument("--scene", default=str(REPO / "samples" / "two_paints.toml"),
                        help="scene file, or default: the scene of flowtex bake mesh.obj")
    parser.add_argument("--log", type=Path)
    args = parser.parse_args()
    scene = default_scene() if args.scene == "default" else load_scene(Path(args.scene))
    scene = dataclasses.replace(scene, resolution=args.resolution, maps=("color", "stain", "wetness"))
    if args.adhesion is not None:
        scene = dataclasses.replace(scene, fluids=[dataclasses.replace(f, adhesion=args.adhesion) for f in scene.fluids])
    if args.surface_tension is not None:
        scene = dataclasses.replace(scene, fluids=[dataclasses.replace(f, surface_tension=args.surface_tension)
                                                   for f in scene.fluids])
    meshes_dir = Path(os.environ.get("FLOWTEX_TEST_MESHES", "/work/shared/meshes"))
    print(f"{'mesh':6s} {'frame':>5s} {'speck':>7s} {'hole':>7s} {'lane':>6s} {'lane_px':>7s} {'gap':>7s} {'bead':>7s} "
          f"{'s':>6s}")
    rows = []
    for name in args.meshes.split(","):
        mesh = uv_sphere(segments=64, rings=32) if name == "sphere" else load_mesh(meshes_dir / f"{name}_triangulated.obj")
        rows += measure(name, mesh, scene, args.frames)
    for name in args.meshes.split(","):
        mine = [r for r in rows if r["mesh"] == name]
        for key in ("speck", "hole", "lane", "gap", "bead"):
            values = np.array([r[key] for r in mine[1:]] or [0.0])
            print(f"{name:6s} {key:7s} max {values.max():8.4f} mean {values.mean():8.4f} (frames 2-{len(mine)})")
    if args.log:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        args.log.write_text(json.dumps({"machine": platform.processor() or platform.machine(),
                                        "cpus": os.cpu_count(), "frames": args.frames, "adhesion": args.adhesion,
                                        "surface_tension": args.surface_tension, "scene": args.scene,
                                        "resolution": args.resolution, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
