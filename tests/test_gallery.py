"""The gallery script works, and the user guide documents every option and scene key there is."""

import argparse
import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flowtex.cli import build_parser
from flowtex.scene import Fluid, Obstacle, Rotation, Scene, Source

REPO = Path(__file__).resolve().parent.parent
GUIDE = REPO / "docs" / "GUIDE.md"
SCRIPT = REPO / "docs" / "make_gallery.py"
BACKGROUND_8BIT = np.array([46, 46, 51])  # make_gallery's BACKGROUND (0.18, 0.18, 0.2) in 8-bit sRGB


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def options(parser: argparse.ArgumentParser) -> list[str]:
    """Every option string (``-o``, ``--out``, ...) of a parser, and its positional arguments' names."""
    names = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        names += action.option_strings or [action.dest]
    return names


def documented(key: str, text: str) -> bool:
    """A key counts as documented when it appears as code: `key` inline, or ``key = ...`` in a TOML block."""
    return re.search(rf"`{re.escape(key)}[` ]", text) is not None or re.search(
        rf"^\s*{re.escape(key)}\s*=", text, re.MULTILINE) is not None


def test_make_gallery_quick_writes_a_picture_with_the_model_on_it(tmp_path):
    result = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--only", "two_paints", "--out", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    png = tmp_path / "two_paints.png"
    assert png.is_file()
    assert f"wrote {png}" in result.stdout
    image = np.asarray(Image.open(png).convert("RGB")).astype(int)
    height, width = image.shape[:2]
    assert width == 4 * height  # three views and the texture
    views = image[:, : 3 * height]
    not_background = np.abs(views - BACKGROUND_8BIT).max(axis=2) > 8
    assert not_background.mean() > 0.3, "the model should fill a good part of each view"
    # the two paints are red and blue: both show somewhere on the model
    red = (views[..., 0] > 120) & (views[..., 1] < 80) & (views[..., 2] < 80)
    blue = (views[..., 2] > 120) & (views[..., 0] < 80)
    assert red.sum() > 100 and blue.sum() > 100
    # the strip of frames: five views from one side, the paint further down in the last than in the first
    frames = np.asarray(Image.open(tmp_path / "two_paints_frames.png").convert("RGB")).astype(int)
    assert frames.shape[1] == 5 * frames.shape[0]
    size = frames.shape[0]
    painted = [(np.abs(frames[:, k * size:(k + 1) * size] - BACKGROUND_8BIT).max(axis=2) > 8)
               & (frames[:, k * size:(k + 1) * size].std(axis=2) > 30) for k in range(5)]
    assert painted[-1].sum() > 1.2 * painted[0].sum()
    gif = tmp_path / "two_paints.gif"
    assert gif.is_file() and gif.stat().st_size < 1_500_000
    with Image.open(gif) as animation:
        assert animation.n_frames > 1
    # a run into another folder leaves the guide's gallery alone
    assert (tmp_path / "two_paints.json").is_file()


def test_make_gallery_refuses_an_unknown_sample(tmp_path):
    result = subprocess.run([sys.executable, str(SCRIPT), "--only", "no_such_sample", "--out", str(tmp_path)],
                            cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert "no_such_sample" in result.stderr
    assert not any(tmp_path.iterdir())


def test_gallery_leaves_the_paper_scenes_to_their_own_script(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPT.parent))
    import make_gallery

    names = {sample.name for sample in make_gallery.find_samples(None)}
    assert "two_paints" in names and not any(name.startswith("paper_") for name in names)
    assert [s.name for s in make_gallery.find_samples(["paper_bunny"])] == ["paper_bunny"]


@pytest.mark.parametrize("command", ["bake", "batch", "preview", "study"])
def test_guide_documents_every_cli_option(command):
    text = GUIDE.read_text(encoding="utf-8")
    missing = [name for name in options(subcommands()[command]) if not documented(name, text)]
    assert not missing, f"docs/GUIDE.md does not mention these options of flowtex {command}: {missing}"


@pytest.mark.parametrize("cls", [Scene, Fluid, Source, Rotation, Obstacle])
def test_guide_documents_every_scene_key(cls):
    text = GUIDE.read_text(encoding="utf-8")
    missing = [f.name for f in dataclasses.fields(cls) if not documented(f.name, text)]
    assert not missing, f"docs/GUIDE.md does not mention these {cls.__name__} keys: {missing}"


def test_guide_links_the_pictures_it_shows():
    text = GUIDE.read_text(encoding="utf-8")
    for target in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
        assert (GUIDE.parent / target).is_file(), f"docs/GUIDE.md shows {target}, which is not there"


def test_guide_toml_examples_load(tmp_path):
    from flowtex.scene_file import load_scene

    text = GUIDE.read_text(encoding="utf-8")
    blocks = re.findall(r"```toml\n(.*?)```", text, re.DOTALL)
    assert blocks
    # the examples' mask images, relative to the scene file
    for name in re.findall(r'image = "([^"]+)"', "".join(blocks)):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((16, 16), 255, dtype=np.uint8)).save(tmp_path / name)
    for i, block in enumerate(blocks):
        path = tmp_path / f"example_{i}.toml"
        path.write_text(block, encoding="utf-8")
        load_scene(path)  # raises FlowtexError naming the key when an example is wrong
