"""Colour conversions and image files: every file is written under a temporary name and renamed.

PNG encoding runs in a thread pool while the next frame simulates (zlib releases the
interpreter lock), so writing images overlaps the simulation.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

# zlib level 1 encodes several times faster than Pillow's default 6, for files about a fifth larger.
PNG_COMPRESS_LEVEL = 1


def srgb_to_linear(c) -> np.ndarray:
    c = np.asarray(c, dtype=np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def to_8bit(values: np.ndarray) -> np.ndarray:
    return (np.clip(values, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


# Linear light quantised to 12 bits keeps every 8-bit sRGB level distinct, and a table lookup
# is far cheaper per texel than the power law.
SRGB8_OF_LINEAR12 = to_8bit(linear_to_srgb(np.linspace(0.0, 1.0, 4096)))


def linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    """8-bit sRGB of linear values in [0, 1] (clipped), through a 4096-entry table."""
    return SRGB8_OF_LINEAR12[(np.clip(c, 0.0, 1.0) * 4095.0 + 0.5).astype(np.int32)]


def write_atomically(path: Path, write) -> None:
    """Calls ``write(temporary_path)``, then renames the result to ``path``; a failure leaves
    ``path`` as it was.

    The temporary file is hidden, beside ``path``, with the same extension (writers such as
    usd-core choose the format by it), and is created by ``write`` itself, so it gets the
    usual permissions rather than mkstemp's private ones.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:12]}{path.suffix}")
    try:
        write(os.fspath(temporary))
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_png(path: Path, image: np.ndarray) -> None:
    """Writes an 8-bit (H, W), (H, W, 3) or (H, W, 4) array as PNG, atomically."""
    write_atomically(path, lambda tmp: Image.fromarray(image).save(tmp, format="PNG", compress_level=PNG_COMPRESS_LEVEL))


def default_encode_workers() -> int:
    """Threads that encode PNGs: all cores but the one driving the simulation, at least two
    (which the 2-core CPU bake shares with its simulation and bake threads), at most eight."""
    return max(2, min(8, (os.cpu_count() or 2) - 1))


class ImageWriter:
    """Writes images in background threads; ``close`` waits and re-raises the first failure.

    Attributes:
        written: Every path written, in the order their writes were collected.
        encode_seconds: Thread time spent encoding and writing, summed over the workers [s].
    """

    def __init__(self, folder: Path, workers: int | None = None):
        self.folder = Path(folder)
        self.workers = workers or default_encode_workers()
        self.pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="flowtex-png")
        self.pending: list[tuple[Path, Future]] = []
        self.written: list[Path] = []
        self.encode_seconds = 0.0
        self._lock = threading.Lock()

    def submit(self, name: str, image: np.ndarray, ready: Callable[[], None] | None = None) -> Future:
        """Queues ``image`` to be written as ``name``; ``ready``, when given, is called first on the
        worker and returns once the image's memory holds it (a GPU copy still in flight)."""
        path = self.folder / name
        future = self.pool.submit(self._write, path, image, ready)
        self.pending.append((path, future))
        self._collect(block=False)
        return future

    def _write(self, path: Path, image: np.ndarray, ready: Callable[[], None] | None) -> None:
        if ready is not None:
            ready()
        start = time.perf_counter()
        write_png(path, image)
        with self._lock:
            self.encode_seconds += time.perf_counter() - start

    def _collect(self, block: bool) -> None:
        still = []
        for path, future in self.pending:
            if block or future.done():
                future.result()
                self.written.append(path)
            else:
                still.append((path, future))
        self.pending = still

    def flush(self) -> None:
        """Waits for every image submitted so far; raises the first error."""
        self._collect(block=True)

    def close(self) -> None:
        """Waits for every image; raises the first error after the rest have finished."""
        try:
            self._collect(block=True)
        finally:
            for _, future in self.pending:
                future.cancel()
            self.pool.shutdown(wait=True)
