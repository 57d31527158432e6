"""The examples run as they are, and do what they say."""

import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

EXAMPLES = Path(__file__).parent.parent / "examples"


def test_minimal_example_bakes_a_stain_and_loses_no_particle(tmp_path):
    result = subprocess.run([sys.executable, str(EXAMPLES / "minimal.py")], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert " 0 lost" in result.stdout
    stain = np.asarray(Image.open(tmp_path / "minimal_stain.png"))
    assert stain.shape == (512, 512, 4) and (stain[..., 3] > 128).mean() > 0.05
