"""Greyscale images in the bake UVs that steer the fluid (obstacle masks, the wettability map).

Each is read once on the host (:func:`read_grey`) and sampled on the device at a particle's
place: :func:`uv_on_face` turns a face and barycentrics into the bake UV, :func:`texel_at` finds
the texel under it and :func:`sample_bilinear` interpolates between the four texel centres
around it. Row 0 of an image is its top (v = 1), as image files store it; UVs outside [0, 1]
clamp to the border texels.
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp
from PIL import Image


def read_grey(path: str | os.PathLike) -> np.ndarray:
    """The image at ``path`` as grey levels in [0, 1] (black 0, white 1), shape (H, W), float32."""
    with Image.open(path) as image:
        return np.asarray(image.convert("L"), dtype=np.float32) / 255.0


@wp.func
def uv_on_face(face_uv: wp.array2d(dtype=wp.vec2), face: int, bary: wp.vec3):
    """The bake UV at barycentrics ``bary`` of ``face`` (``face_uv`` holds each face's corner UVs)."""
    return bary[0] * face_uv[face, 0] + bary[1] * face_uv[face, 1] + bary[2] * face_uv[face, 2]


@wp.func
def texel_at(pixels: wp.array2d(dtype=float), uv: wp.vec2):
    """(row, column) of the texel whose square holds ``uv``."""
    height = pixels.shape[0]
    width = pixels.shape[1]
    col = wp.clamp(int(uv[0] * float(width)), 0, width - 1)
    row = wp.clamp(int((1.0 - uv[1]) * float(height)), 0, height - 1)
    return wp.vec2i(row, col)


@wp.func
def sample_bilinear(pixels: wp.array2d(dtype=float), uv: wp.vec2):
    """The image at ``uv``, interpolated bilinearly between texel centres."""
    height = pixels.shape[0]
    width = pixels.shape[1]
    x = wp.clamp(uv[0] * float(width) - 0.5, 0.0, float(width - 1))
    y = wp.clamp((1.0 - uv[1]) * float(height) - 0.5, 0.0, float(height - 1))
    col = int(x)
    row = int(y)
    fx = x - float(col)
    fy = y - float(row)
    col1 = wp.min(col + 1, width - 1)
    row1 = wp.min(row + 1, height - 1)
    top = (1.0 - fx) * pixels[row, col] + fx * pixels[row, col1]
    bottom = (1.0 - fx) * pixels[row1, col] + fx * pixels[row1, col1]
    return (1.0 - fy) * top + fy * bottom
