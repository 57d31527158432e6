"""The scripts that remake the docs' pictures work."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parent.parent
PAPER_PICTURES = REPO / "docs" / "make_paper_pictures.py"
BACKGROUND_8BIT = np.array([46, 46, 51])  # make_gallery's BACKGROUND (0.18, 0.18, 0.2) in 8-bit sRGB


def runs(indices: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive integers in a sorted array, as (first, last) pairs."""
    breaks = np.flatnonzero(np.diff(indices) > 1)
    return list(zip(indices[np.r_[0, breaks + 1]], indices[np.r_[breaks, len(indices) - 1]]))


def test_make_paper_pictures_quick_shows_both_solvers_on_the_letters(tmp_path):
    result = subprocess.run(
        [sys.executable, str(PAPER_PICTURES), "--quick", "--only", "paper_sph_letters", "--out", str(tmp_path)],
        # this tree's flowtex, whichever one is installed
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    png, info_path = tmp_path / "paper_sph_letters.png", tmp_path / "paper_sph_letters.json"
    assert png.is_file() and info_path.is_file()

    info = json.loads(info_path.read_text(encoding="utf-8"))
    assert [b["solver"] for b in info["bakes"]] == ["field", "neighbor"]
    assert info["device"] == "cpu" and info["quick"] is True
    assert info["frames_shown"][0] == 1 and info["frames_shown"][-1] == info["frames"]
    for summary in info["bakes"]:
        assert summary["particles"] > 0 and summary["errors"]["particles_lost"] == 0

    # two rows (field solver, neighbour solver) of five square panels: four colour frames and the stain
    image = np.asarray(Image.open(png).convert("RGB")).astype(int)
    panel = np.abs(image - BACKGROUND_8BIT).max(axis=2) > 8
    panel_rows = runs(np.flatnonzero(panel.mean(axis=1) > 0.9))
    assert len(panel_rows) == 2
    panel_columns = runs(np.flatnonzero(panel[panel_rows[0][0]:panel_rows[0][1] + 1].all(axis=0)))
    assert len(panel_columns) == 5
    sides = {last - first + 1 for first, last in panel_rows + panel_columns}
    assert len(sides) == 1, f"panels should be equal squares, got sides {sides}"
    # the blue paint shows in every panel
    blue = (image[..., 2] > 150) & (image[..., 0] < 80)
    for top, bottom in panel_rows:
        for left, right in panel_columns:
            assert blue[top:bottom + 1, left:right + 1].mean() > 0.1
