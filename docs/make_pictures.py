"""Remakes the pictures in the README and docs from real bakes.

    FLOWTEX_TEST_MESHES=../shared/meshes python docs/make_pictures.py

Bakes spot (from the shared meshes) with two paints that cling, leave a film and dry, and renders
the stain map on the model from three sides beside the stain texture itself, into
docs/images/spot_bake.png, and at five frames from one side into docs/images/spot_frames.png;
and bakes a glaze on
a UV sphere with its normal map, rendered with the colour map alone, then lit with the normal map,
beside the normal map itself, into docs/images/normal_map_lighting.png.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from flowtex.bake import bake
from flowtex.preview import Renderer, render_view
from flowtex.primitives import uv_sphere
from flowtex.scene import Fluid, Scene
from make_gallery import frame_strip

HERE = Path(__file__).parent


def spot_picture(meshes: Path, out: Path, frames_out: Path) -> None:
    """Two paints that cling (adhesion), leave a film as they run and dry: the last frame's stain
    from three sides beside the texture, and a strip of five frames from one side."""
    paint = dict(adhesion=5.0, deposit_rate=1.0e-4, drying_time=2.5)
    scene = Scene(fluids=[Fluid(name="red", color=(0.80, 0.08, 0.10), **paint),
                          Fluid(name="blue", color=(0.10, 0.35, 0.85), viscosity=0.002, **paint)],
                  particle_count=4000, frames=72, maps=("color", "stain"))
    with tempfile.TemporaryDirectory() as tmp:
        result = bake(meshes / "spot_triangulated.obj", scene, out_dir=tmp, device="cpu")
        stain = np.asarray(Image.open(Path(tmp) / f"stain.{scene.frames:04d}.png"))
        frame_strip(Renderer(result.mesh, device="cpu"), Path(tmp), scene.frames, scene.fps, 384).save(frames_out)
        print(f"wrote {frames_out}")
    views = [render_view(result.mesh, stain, width=512, height=512, yaw_deg=yaw, pitch_deg=pitch)
             for yaw, pitch in ((35.0, 25.0), (150.0, 10.0), (-100.0, 15.0))]
    texture = Image.fromarray(stain).convert("RGBA").resize((512, 512))
    sheet = Image.new("RGB", (4 * 512, 512), (46, 46, 51))
    for k, view in enumerate(views):
        sheet.paste(Image.fromarray(view), (k * 512, 0))
    sheet.paste(texture, (3 * 512, 0), texture)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    print(f"wrote {out}")


def normal_map_picture(out: Path) -> None:
    """A glaze 3 mm thick, 16 frames (0.6 s) after it was poured on a UV sphere: colour only, lit with
    its normal map, and the normal map."""
    scene = Scene(fluids=[Fluid(name="glaze", color=(0.85, 0.55, 0.12), film_thickness=0.003, viscosity=0.01)],
                  particle_count=4000, frames=16, maps=("color", "normal"))
    with tempfile.TemporaryDirectory() as tmp:
        result = bake(uv_sphere(segments=64, rings=32), scene, out_dir=tmp, device="cpu")
        color = np.asarray(Image.open(Path(tmp) / f"color.{scene.frames:04d}.png"))
        normal_file = Image.open(Path(tmp) / f"normal.{scene.frames:04d}.png").convert("RGB")
    normal = np.asarray(normal_file, dtype=np.float32) / 255.0  # the 16-bit map's high bytes
    renderer = Renderer(result.mesh, device="cpu")
    view = renderer.cast(512, 512, 30.0, 35.0)
    sheet = Image.new("RGB", (3 * 512, 512), (46, 46, 51))
    sheet.paste(Image.fromarray(renderer.shade(view, color)), (0, 0))
    sheet.paste(Image.fromarray(renderer.shade(view, color, normal_map=normal)), (512, 0))
    sheet.paste(normal_file.resize((512, 512)), (1024, 0))
    sheet.save(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    spot_picture(Path(os.environ.get("FLOWTEX_TEST_MESHES", "../shared/meshes")), HERE / "images" / "spot_bake.png",
                 HERE / "images" / "spot_frames.png")
    normal_map_picture(HERE / "images" / "normal_map_lighting.png")
