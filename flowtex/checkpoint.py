"""Checkpoints of a bake in progress, so ``--resume`` continues it with the same images.

A checkpoint is one ``checkpoint.npz`` in the output folder: the simulation at the start of a
frame and the baker's accumulated maps up to the frame before, plus a fingerprint of the mesh
and scene it belongs to. It is written atomically at frame boundaries and removed when the
bake finishes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from flowtex.errors import FlowtexError
from flowtex.images import write_atomically
from flowtex.mesh_io import MeshData
from flowtex.scene import Scene

CHECKPOINT_NAME = "checkpoint.npz"
# raised whenever the arrays a checkpoint holds change, so an older one is refused by name
CHECKPOINT_FORMAT = 2


def fingerprint(mesh: MeshData, scene: Scene, device: str) -> str:
    """A digest of everything that decides the images: the mesh's geometry and UVs, every scene
    setting and the device (CPU and GPU round differently), and the checkpoint's format."""
    digest = hashlib.sha256(f"flowtex checkpoint {CHECKPOINT_FORMAT}".encode())
    for array in (mesh.points, mesh.faces, mesh.face_uvs):
        digest.update(np.ascontiguousarray(array).tobytes())
    digest.update(repr(scene).encode())
    digest.update(device.encode())
    return digest.hexdigest()


def save(out_dir: Path, frame: int, key: str, simulation_arrays: dict, baker_arrays: dict) -> None:
    """Writes the checkpoint for resuming at ``frame`` (the simulation is at its start)."""
    arrays = {f"sim/{k}": v for k, v in simulation_arrays.items()}
    arrays.update({f"baker/{k}": v for k, v in baker_arrays.items()})
    arrays["frame"] = np.array(frame)
    arrays["fingerprint"] = np.array(key)
    write_atomically(out_dir / CHECKPOINT_NAME, lambda tmp: np.savez(tmp, **arrays))


def load(out_dir: Path, key: str) -> tuple[int, dict, dict] | None:
    """The checkpoint's frame, simulation and baker arrays; None when there is none.

    Raises:
        FlowtexError: The checkpoint belongs to another mesh, scene or device.
    """
    path = out_dir / CHECKPOINT_NAME
    if not path.is_file():
        return None
    with np.load(path) as data:
        if str(data["fingerprint"]) != key:
            raise FlowtexError(f"{path}: this checkpoint was made with another mesh, other settings, another "
                               "device or an older flowtex; resume with the same command and version, or bake "
                               "again without --resume")
        simulation = {k[len("sim/"):]: data[k] for k in data.files if k.startswith("sim/")}
        baker = {k[len("baker/"):]: data[k] for k in data.files if k.startswith("baker/")}
        return int(data["frame"]), simulation, baker


def remove(out_dir: Path) -> None:
    (out_dir / CHECKPOINT_NAME).unlink(missing_ok=True)
