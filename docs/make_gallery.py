"""Remakes the gallery of docs/GUIDE.md from real bakes of every sample scene.

    python docs/make_gallery.py                  # every samples/*.toml, at the sample's own settings
    python docs/make_gallery.py --quick          # frames, resolution and particles capped: well under a minute
    python docs/make_gallery.py --only two_paints --out /tmp/gallery
    python docs/make_gallery.py --guide-only     # rewrite the guide's gallery from the pictures already made

Other options: ``--device`` (default cpu), ``--no-gif``.

Each ``samples/<name>.toml`` but the paper's scenes (``paper_*.toml``, pictured by
docs/make_paper_pictures.py) is baked on the CPU (``--device`` to change it) on a UV sphere,
``flowtex.primitives.uv_sphere(segments=64, rings=32)``, or on the mesh a comment line in the
sample names:

    # mesh: ../shared/meshes/spot_triangulated.obj

(relative to the repository root; a sample whose mesh is missing is skipped with a message). The
sample's first other comment line is its description. The bake uses the sample's own settings,
with the ``color`` and ``stain`` maps added when it doesn't ask for them, since the pictures show
them. Into the output folder (``docs/images/gallery/`` by default) go, per sample:

- ``<name>.png``: the last frame's stain map on the model from three sides, and the stain texture
  itself over a checkerboard;
- ``<name>_frames.png``: the stain map on the model from one side at five frames spread over the
  sequence, each labelled with its time;
- ``<name>.gif``: the colour map over the frames from one side (kept under ``GIF_MAX_BYTES``);
- ``<name>.json``: what was baked (mesh, frames, resolution, particles, wall time) and the
  description, from which the gallery section of docs/GUIDE.md is rewritten.

The guide's gallery section (between the ``GALLERY_START`` and ``GALLERY_END`` markers) is rewritten
only when the output is the default folder, so a run into another folder leaves the guide alone.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SAMPLES = REPO / "samples"
DEFAULT_OUT = HERE / "images" / "gallery"
GUIDE = HERE / "GUIDE.md"
GALLERY_START = "<!-- gallery: made by docs/make_gallery.py; edits between these markers are overwritten -->"
GALLERY_END = "<!-- end of gallery -->"

DEFAULT_MESH = "uv_sphere(segments=64, rings=32)"
PAPER_SAMPLE_PREFIX = "paper_"
VIEWS = ((30.0, 25.0), (150.0, 10.0), (-90.0, -25.0))
"""(yaw, pitch) of the strip's views [degrees]: front right looking down, back left, and the side
from below, where fluid that ran down under gravity ends up."""

QUICK_CAPS = {"frames": 12, "resolution": 256, "particle_count": 1000, "field_resolution": 128}
"""Upper limits on the sample's settings with --quick."""

VIEW_SIZE = {False: 384, True: 192}
GIF_SIZE = {False: 256, True: 160}
GIF_MAX_FRAMES = {False: 36, True: 12}
GIF_MAX_BYTES = 1_400_000
STRIP_FRAMES = 5
"""Sizes [pixels] of each view in the strip and of the animation, by --quick, and the limits that keep
the animation small: frames shown (evenly spread over the sequence, first and last included) and bytes
(the animation is remade smaller until it fits)."""

BACKGROUND = (0.18, 0.18, 0.2)
CHECKER = ((200, 200, 200), (232, 232, 232))
CHECKER_TILE = 16
LABEL_COLOR = (235, 235, 235)
LABEL_SHADOW = (20, 20, 22)


@dataclass
class Sample:
    """A sample scene file and what its comments say: its description and, optionally, its mesh."""

    name: str
    path: Path
    description: str
    mesh: str | None


def read_sample(path: Path) -> Sample:
    """The sample's description (its first comment line other than ``# mesh:``) and its ``# mesh:`` line."""
    description, mesh = "", None
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line.startswith("#"):
            continue
        text = line.lstrip("#").strip()
        if text.lower().startswith("mesh:"):
            mesh = mesh or text[len("mesh:"):].strip()
        elif not description and text:
            description = text
    return Sample(name=path.stem, path=path, description=description, mesh=mesh)


def find_samples(only: list[str] | None) -> list[Sample]:
    """The samples to picture: those named in ``only``, else every sample but the paper's scenes,
    which docs/make_paper_pictures.py pictures on their own meshes (the 227k one wants a GPU)."""
    samples = [read_sample(p) for p in sorted(SAMPLES.glob("*.toml"))]
    if not only:
        return [s for s in samples if not s.name.startswith(PAPER_SAMPLE_PREFIX)]
    known = {s.name for s in samples}
    unknown = [name for name in only if name not in known]
    if unknown:
        raise SystemExit(f"make_gallery: no sample named {', '.join(unknown)} in {SAMPLES} "
                         f"(there are: {', '.join(sorted(known))})")
    samples = [s for s in samples if s.name in only]
    return samples


def resolve_mesh(sample: Sample):
    """The mesh to bake the sample on and its name, or (None, why) when the named file is missing."""
    from flowtex.mesh_io import load_mesh
    from flowtex.primitives import uv_sphere

    if sample.mesh is None:
        return uv_sphere(segments=64, rings=32), DEFAULT_MESH
    path = Path(sample.mesh)
    if not path.is_absolute():
        path = REPO / path
    if not path.is_file():
        return None, f"its mesh {sample.mesh} is not a file (looked for {path.resolve()})"
    return load_mesh(path), sample.mesh


def gallery_scene(sample: Sample, quick: bool):
    """The sample's scene, capped with --quick, with the maps the pictures need."""
    from flowtex.scene_file import load_scene

    scene = load_scene(sample.path)
    if quick:
        for key, cap in QUICK_CAPS.items():
            # "auto" field maps follow the capped particle count
            if getattr(scene, key) != "auto":
                setattr(scene, key, min(getattr(scene, key), cap))
    scene.maps = tuple(scene.maps) + tuple(m for m in ("color", "stain") if m not in scene.maps)
    return scene


def read_frame(folder: Path, name: str, frame: int) -> np.ndarray:
    with Image.open(folder / f"{name}.{frame:04d}.png") as image:
        return np.asarray(image.convert("RGBA"))


def font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the small bitmap font
        return ImageFont.load_default()


def label(image: Image.Image, xy: tuple[int, int], text: str, size: int) -> None:
    draw = ImageDraw.Draw(image)
    face = font(size)
    draw.text((xy[0] + 1, xy[1] + 1), text, font=face, fill=LABEL_SHADOW)
    draw.text(xy, text, font=face, fill=LABEL_COLOR)


def checkerboard(size: int) -> Image.Image:
    y, x = np.mgrid[0:size, 0:size]
    light = (((x // CHECKER_TILE) + (y // CHECKER_TILE)) % 2 == 0)[..., None]
    return Image.fromarray(np.where(light, *CHECKER).astype(np.uint8)).convert("RGBA")


def strip(renderer, stain: np.ndarray, size: int, title: str, frame_text: str) -> Image.Image:
    """Three views of the model wearing ``stain`` and the texture itself, side by side."""
    sheet = Image.new("RGB", ((len(VIEWS) + 1) * size, size))
    for k, (yaw, pitch) in enumerate(VIEWS):
        view = renderer.cast(size, size, yaw, pitch)
        sheet.paste(Image.fromarray(renderer.shade(view, stain, BACKGROUND)), (k * size, 0))
    texture = Image.fromarray(stain).convert("RGBA").resize((size, size), Image.Resampling.LANCZOS)
    sheet.paste(Image.alpha_composite(checkerboard(size), texture).convert("RGB"), (len(VIEWS) * size, 0))
    text_size = max(10, size // 24)
    label(sheet, (8, 6), title, text_size)
    label(sheet, (8, size - text_size - 10), frame_text, text_size)
    label(sheet, (len(VIEWS) * size + 8, 6), "stain texture", text_size)
    return sheet


def frame_strip(renderer, folder: Path, frames: int, fps: float, size: int) -> Image.Image:
    """The stain map on the model from the first view at STRIP_FRAMES frames spread over the
    sequence, side by side, each labelled with its time: how the paint ran, thinned and dried."""
    shown = spread(frames, STRIP_FRAMES)
    view = renderer.cast(size, size, *VIEWS[0])
    sheet = Image.new("RGB", (len(shown) * size, size))
    text_size = max(10, size // 24)
    for k, frame in enumerate(shown):
        sheet.paste(Image.fromarray(renderer.shade(view, read_frame(folder, "stain", frame), BACKGROUND)), (k * size, 0))
        label(sheet, (k * size + 8, size - text_size - 10), f"{(frame - 1) / fps:.2f} s", text_size)
    return sheet


def spread(count: int, most: int) -> list[int]:
    """At most ``most`` frame numbers of 1..count, evenly spread, first and last included."""
    return sorted({int(round(x)) for x in np.linspace(1, count, min(most, count))})


def write_gif(path: Path, renders: list[np.ndarray], frame_ms: float) -> None:
    """An endlessly looping GIF with one palette for every frame (so colours don't flicker)."""
    step = max(1, len(renders) // 8)
    palette = Image.fromarray(np.concatenate(renders[::step])).quantize(255, method=Image.Quantize.MEDIANCUT)
    frames = [Image.fromarray(r).quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG) for r in renders]
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=round(frame_ms),
                   loop=0, optimize=True)


def animation(renderer, folder: Path, frames: int, fps: float, size: int, most: int, out: Path) -> int:
    """Writes the colour map over the frames from the first view; returns the file's size [bytes]."""
    shown = spread(frames, most)
    while True:
        view = renderer.cast(size, size, *VIEWS[0])
        renders = [renderer.shade(view, read_frame(folder, "color", f), BACKGROUND) for f in shown]
        # the shown frames span the sequence, so together they last as long as it does
        frame_ms = 1000.0 / fps * max(1, shown[-1] - shown[0] + 1) / len(shown)
        write_gif(out, renders, frame_ms)
        written = out.stat().st_size
        if written <= GIF_MAX_BYTES or size <= 96:
            return written
        size = int(size * math.sqrt(GIF_MAX_BYTES / written) * 0.95)


def make(sample: Sample, out: Path, *, quick: bool, device: str, gif: bool) -> dict | None:
    """Bakes one sample and writes its pictures; returns what was made, or None when skipped."""
    from flowtex.bake import bake
    from flowtex.preview import Renderer

    mesh, mesh_name = resolve_mesh(sample)
    if mesh is None:
        print(f"skipped {sample.name}: {mesh_name}")
        return None
    scene = gallery_scene(sample, quick)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"flowtex_gallery_{sample.name}_") as tmp:
        folder = Path(tmp)
        result = bake(mesh, scene, out_dir=folder, device=device)
        bake_s = time.perf_counter() - started
        report = result.report
        last = report["frames_written"]
        renderer = Renderer(result.mesh, device=device)
        picture = strip(renderer, read_frame(folder, "stain", last), VIEW_SIZE[quick], sample.name,
                        f"frame {last}, {(last - 1) / scene.fps:.2f} s")
        out.mkdir(parents=True, exist_ok=True)
        png = out / f"{sample.name}.png"
        picture.save(png, optimize=True)
        frames_png = out / f"{sample.name}_frames.png"
        frame_strip(renderer, folder, last, scene.fps, VIEW_SIZE[quick]).save(frames_png, optimize=True)
        written = [png, frames_png]
        gif_path = out / f"{sample.name}.gif"
        if gif:
            animation(renderer, folder, last, scene.fps, GIF_SIZE[quick], GIF_MAX_FRAMES[quick], gif_path)
            written.append(gif_path)
        else:
            gif_path.unlink(missing_ok=True)
    info = {
        "sample": sample.name,
        "description": sample.description,
        "mesh": mesh_name,
        "quick": quick,
        "frames": scene.frames,
        "fps": scene.fps,
        "resolution": scene.resolution,
        "particles": report["particles"]["count"],
        "fluids": [f["name"] for f in report["particles"]["fluids"]],
        "maps": list(scene.maps),
        "device": report["device"],
        "bake_s": round(bake_s, 1),
        "total_s": round(time.perf_counter() - started, 1),
        "errors": report["errors"],
        "png": png.name,
        "frames_png": frames_png.name,
        "gif": gif_path.name if gif else None,
    }
    info_path = out / f"{sample.name}.json"
    info_path.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    written.append(info_path)
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return info


def gallery_section(out: Path) -> str:
    """The guide's gallery, one entry per sample pictured in ``out`` (from the .json beside each picture)."""
    lines = [GALLERY_START, ""]
    pictured = [s for s in find_samples(None) if (out / f"{s.name}.json").is_file()]
    for sample in pictured:
        info = json.loads((out / f"{sample.name}.json").read_text(encoding="utf-8"))
        rel = (out / sample.name).relative_to(HERE).as_posix()
        lines += [f"### {sample.name}", "", sample.description or info.get("description", ""), "",
                  f"![{sample.name}: three views of the stain map on the model, and the stain texture]({rel}.png)", ""]
        if info.get("frames_png"):
            lines += [f"![{sample.name}: the stain map on the model over the sequence]({rel}_frames.png)", ""]
        made = (f"`samples/{sample.name}.toml` on `{info['mesh']}`: {info['frames']} frames at {info['fps']:g} fps, "
                f"{info['resolution']}x{info['resolution']} texels, {info['particles']} particles "
                f"({', '.join(info['fluids'])}); baked in {info['bake_s']} s on {info['device']}"
                + (" with `--quick`" if info.get("quick") else "") + ".")
        if info.get("gif"):
            made += f" [Animation]({rel}.gif) (colour map)."
        lines += [made, ""]
    if not pictured:
        lines += ["(No pictures yet: run `python docs/make_gallery.py`.)", ""]
    lines.append(GALLERY_END)
    return "\n".join(lines)


def update_guide(out: Path) -> bool:
    """Rewrites the gallery section of docs/GUIDE.md; False when the guide has no markers."""
    if not GUIDE.is_file():
        return False
    text = GUIDE.read_text(encoding="utf-8")
    start, end = text.find(GALLERY_START), text.find(GALLERY_END)
    if start < 0 or end < start:
        return False
    GUIDE.write_text(text[:start] + gallery_section(out) + text[end + len(GALLERY_END):], encoding="utf-8")
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Bake every sample scene and picture it for the guide's gallery.")
    parser.add_argument("--quick", action="store_true",
                        help=f"cap the samples' settings ({', '.join(f'{k} {v}' for k, v in QUICK_CAPS.items())}) "
                             "and picture sizes, for a run of well under a minute")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the pictures")
    parser.add_argument("--only", action="append", metavar="NAME",
                        help="bake only this sample (a samples/NAME.toml); may be given several times")
    parser.add_argument("--device", default="cpu", help="Warp device of the bakes and renders")
    parser.add_argument("--no-gif", action="store_true", help="skip the animations")
    parser.add_argument("--guide-only", action="store_true",
                        help="bake nothing: rewrite the guide's gallery section from the pictures already made")
    args = parser.parse_args(argv)
    if args.guide_only:
        if not update_guide(args.out):
            print(f"make_gallery: {GUIDE} has no gallery markers")
            return 1
        print(f"wrote the gallery section of {GUIDE}")
        return 0

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no start-up banner or kernel-load lines
    samples = find_samples(args.only)
    if not samples:
        print(f"make_gallery: no samples in {SAMPLES}")
        return 1
    from flowtex.errors import FlowtexError

    started = time.perf_counter()
    made, failed = [], []
    for sample in samples:
        try:
            info = make(sample, args.out, quick=args.quick, device=args.device, gif=not args.no_gif)
        except FlowtexError as error:  # a sample that doesn't bake: say why and go on with the rest
            print(f"failed {sample.name}: {error}")
            failed.append(sample.name)
            continue
        if info is not None:
            made.append(info)
            print(f"{sample.name}: {info['total_s']} s (bake {info['bake_s']} s)")
    print(f"made {len(made)} of {len(samples)} samples in {time.perf_counter() - started:.1f} s"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    if args.out.resolve() == DEFAULT_OUT.resolve() and update_guide(args.out):
        print(f"wrote the gallery section of {GUIDE}")
    return 0 if made and not failed else 1


if __name__ == "__main__":
    sys.exit(main())
