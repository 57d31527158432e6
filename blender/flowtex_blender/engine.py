"""The flowtex engine as a background process, and what a bake folder holds; no bpy here.

The add-on never imports flowtex: Blender's Python is not the user's, and a bake would freeze
Blender's UI. It runs ``flowtex bake --progress json`` (the flowtex on PATH, or
``<python> -m flowtex.cli`` with the Python set in the add-on's preferences) and reads one JSON line
a frame from its stdout. Cancelling sends SIGINT, the Ctrl-C flowtex answers by finishing the frame
in flight, keeping every finished frame and writing report.json with status "interrupted".
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

COLOR_MAPS = ("color", "stain", "composite")
"""Maps whose images are colours (sRGB); every other map is data (Non-Color)."""

_FRAME_FILE = re.compile(r"^(?P<stem>[A-Za-z0-9_\-]+)\.(?P<frame>\d{4})(\.(?P<tile>\d{4}))?\.(?P<extension>png|exr)$")
"""A bake image: ``<map>.<frame:04d>.<ext>``, on UDIM tiles ``<map>.<frame:04d>.<tile>.<ext>``."""

TILE_TOKEN = "<UDIM>"
"""Where a tiled image's file name has its tile number, as Blender's tiled images read it."""


class EngineError(Exception):
    """The engine cannot run or its bake failed; the message says why and what to do."""


def engine_command(python: str = "") -> list[str]:
    """The command that runs flowtex: ``<python> -m flowtex.cli`` when ``python`` is set, else the
    ``flowtex`` found on PATH.

    Raises:
        EngineError: That Python does not exist or has no flowtex, or no flowtex is on PATH.
    """
    if not python:
        found = shutil.which("flowtex")
        if found is None:
            raise EngineError("flowtex is not on PATH: install it (pip install flowtex) or set the Python "
                              "that has it in the add-on's preferences (Edit > Preferences > Add-ons > flowtex)")
        return [found]
    if not Path(python).is_file():
        raise EngineError(f"{python}: no such Python; set the flowtex add-on's Python to an interpreter "
                          "that has flowtex installed")
    try:
        probe = subprocess.run([python, "-c", "import importlib.util, sys; "
                                "sys.exit(importlib.util.find_spec('flowtex') is None)"],
                               capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise EngineError(f"{python}: cannot run it ({error}); set the add-on's Python to a Python "
                          "interpreter that has flowtex") from None
    if probe.returncode != 0:
        raise EngineError(f"{python} has no flowtex: run '{python} -m pip install flowtex', or set the "
                          "add-on's Python to one that has it")
    return [python, "-m", "flowtex.cli"]


@dataclass
class BakeSettings:
    """What the panel asks of a bake; None leaves the engine's (or the scene file's) value."""

    resolution: int = 256
    frames: int = 24
    fps: float | None = None
    particles: int = 3000
    fluid_colors: list[str] = field(default_factory=list)
    gravity: tuple[float, float, float] | None = (0.0, 0.0, -9.81)
    maps: tuple[str, ...] = ("color", "stain", "wetness", "mask")
    device: str = ""
    scene_file: str = ""
    meters_per_unit: float | None = None


def bake_arguments(mesh: Path, out_dir: Path, settings: BakeSettings) -> list[str]:
    """``flowtex bake`` arguments for ``settings``. With a scene file, its fluids and gravity stay
    the file's (a scene file names its fluids and sets its own axes); the panel's sizes override it."""
    args = ["bake", str(mesh), "--out", str(out_dir), "--progress", "json",
            "--resolution", str(settings.resolution), "--frames", str(settings.frames),
            "--particles", str(settings.particles), "--maps", ",".join(settings.maps)]
    if settings.fps is not None:
        args += ["--fps", f"{settings.fps:g}"]
    if settings.scene_file:
        args += ["--scene", settings.scene_file]
    else:
        if settings.fluid_colors:
            args += ["--fluids", ",".join(settings.fluid_colors)]
        if settings.gravity is not None:
            args += ["--gravity", ",".join(f"{g:g}" for g in settings.gravity)]
    if settings.device:
        args += ["--device", settings.device]
    if settings.meters_per_unit is not None:
        args += ["--meters-per-unit", f"{settings.meters_per_unit:g}"]
    return args


def hex_color(rgb) -> str:
    """``#rrggbb`` of an sRGB colour with channels in [0, 1]."""
    return "#" + "".join(f"{round(min(max(c, 0.0), 1.0) * 255):02x}" for c in rgb[:3])


class BakeProcess:
    """A running ``flowtex bake``: its progress, its messages, and a way to stop it.

    Two threads read the process's stdout (progress lines) and stderr (messages) into queues, so
    :meth:`poll`, called from a Blender timer, never blocks.

    Raises:
        EngineError: The command cannot be started.
    """

    def __init__(self, command: list[str], *, env: dict | None = None):
        try:
            self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                            bufsize=1, env=env)
        except OSError as error:
            raise EngineError(f"cannot start {command[0]} ({error.strerror})") from None
        self.frames_done = 0
        self.frames = 0
        self.messages: list[str] = []
        self.cancelled = False
        self._lines: queue.Queue[tuple[str, str]] = queue.Queue()
        self._readers = [threading.Thread(target=self._read, args=(stream, name), daemon=True)
                         for stream, name in ((self.process.stdout, "out"), (self.process.stderr, "err"))]
        for reader in self._readers:
            reader.start()

    def _read(self, stream, name: str) -> None:
        for line in stream:
            self._lines.put((name, line.rstrip("\n")))

    def poll(self) -> int | None:
        """Takes in what the process printed since the last call; returns its exit code once it has
        ended and all its output is read, else None."""
        code = self.process.poll()
        if code is not None:
            for reader in self._readers:
                reader.join(timeout=5)
        while True:
            try:
                name, line = self._lines.get_nowait()
            except queue.Empty:
                break
            if name == "out" and line.startswith("{"):
                progress = json.loads(line)
                self.frames_done, self.frames = progress["frames_done"], progress["frames"]
            elif line.strip():
                self.messages.append(line)
        return code

    def cancel(self) -> None:
        """Asks the bake to stop as Ctrl-C does: it keeps the frames it finished and says so in
        report.json. Windows has no SIGINT for another process; there the bake is terminated, and
        the frames already on disk stay (each image is written whole, then renamed)."""
        self.cancelled = True
        if self.process.poll() is None:
            if sys.platform == "win32":
                self.process.terminate()
            else:
                self.process.send_signal(signal.SIGINT)

    def error_message(self) -> str:
        """The engine's own one-line error, or its last message."""
        errors = [m for m in self.messages if m.startswith("flowtex: error:")]
        return (errors or self.messages or [f"flowtex exited with code {self.process.returncode}"])[-1]


@dataclass
class BakeFolder:
    """What a bake folder holds, read from its files and report.json.

    Attributes:
        folder: The folder.
        sequences: Each image sequence's stem ("color", "mask_paint", ...) with its frame count:
            frames 1 to n are all there. A cancelled bake's are its finished frames.
        fps: The bake's frames per second (report.json's scene.fps), None without a report.
        status: report.json's status ("finished", "interrupted", ...), None without a report.
        uvs_generated: Whether flowtex made its own UVs (the mesh's were missing or repeated), so
            the images fit ``mesh.obj`` and not the object's UVs.
        tiles: The UDIM tiles the images are cut into (report.json's mesh.udim_tiles, else the
            files' own), ascending; empty for one image a frame. A frame counts only where every
            tile of it is there.
        extensions: Each sequence's file type, "png" or "exr", by stem.
        height_scale_m: The film thickness [m] a height map's 1 stands for (report.json's
            maps.height.height_scale_m), None without one.
        meters_per_unit: Metres per unit of the baked mesh, which the add-on wrote in Blender's
            units (report.json's scene.meters_per_unit), 1 without a report.
    """

    folder: Path
    sequences: dict[str, int]
    fps: float | None
    status: str | None
    uvs_generated: bool
    tiles: tuple[int, ...] = ()
    extensions: dict[str, str] = field(default_factory=dict)
    height_scale_m: float | None = None
    meters_per_unit: float = 1.0

    @property
    def frames(self) -> int:
        """Frames every sequence has."""
        return min(self.sequences.values())

    @staticmethod
    def is_color(stem: str) -> bool:
        return stem in COLOR_MAPS

    def file_name(self, stem: str, frame: int | str, tile: int | str | None = None) -> str:
        """A file of sequence ``stem``: frame ``frame`` (a number, or ``####``), on tile ``tile``
        (a number, or ``<UDIM>``) when the bake has tiles, the first tile when None."""
        frame = frame if isinstance(frame, str) else f"{frame:04d}"
        tile_part = f".{self.tiles[0] if tile is None else tile}" if self.tiles else ""
        return f"{stem}.{frame}{tile_part}.{self.extensions.get(stem, 'png')}"

    @property
    def height_displacement_scale(self) -> float | None:
        """Blender units of displacement per unit of the height map: height_scale_m in the mesh's
        units, the units of the object the bake was made from."""
        if self.height_scale_m is None:
            return None
        return self.height_scale_m / self.meters_per_unit

    @classmethod
    def read(cls, folder: str | os.PathLike) -> BakeFolder:
        """Reads a bake folder.

        Raises:
            EngineError: The folder has no ``<map>.0001.png`` (or ``.exr``, or per tile) images.
        """
        folder = Path(folder)
        report = read_report(folder)
        found: dict[str, dict[int, set]] = {}
        extensions: dict[str, str] = {}
        for path in folder.iterdir() if folder.is_dir() else ():
            match = _FRAME_FILE.match(path.name)
            if match:
                tile = int(match["tile"]) if match["tile"] else None
                found.setdefault(match["stem"], {}).setdefault(int(match["frame"]), set()).add(tile)
                extensions[match["stem"]] = match["extension"]
        files_tiles = {tile for frames in found.values() for tiles in frames.values() for tile in tiles}
        tiles = tuple(report.get("mesh", {}).get("udim_tiles") or sorted(t for t in files_tiles if t is not None))
        whole = set(tiles) if tiles else {None}
        sequences = {}
        for stem, frames in sorted(found.items()):
            count = 0
            while whole <= frames.get(count + 1, set()):
                count += 1
            if count:
                sequences[stem] = count
        if not sequences:
            raise EngineError(f"{folder}: no bake images (<map>.0001.png) in it; pick a flowtex bake folder")
        height = report.get("maps", {}).get("height", {})
        return cls(folder=folder, sequences=sequences, fps=report.get("scene", {}).get("fps"),
                   status=report.get("status"),
                   uvs_generated=bool(report.get("mesh", {}).get("uvs_generated")),
                   tiles=tiles, extensions={stem: extensions[stem] for stem in sequences},
                   height_scale_m=height.get("height_scale_m"),
                   meters_per_unit=float(report.get("scene", {}).get("meters_per_unit") or 1.0))


def read_report(folder: Path) -> dict:
    """A bake folder's report.json, or {} where it has none."""
    path = Path(folder) / "report.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def stage_fps(stage_text: str) -> float | None:
    """``timeCodesPerSecond`` of a USD text stage (.usda), which flowtex sets to the bake's fps."""
    match = re.search(r"^\s*timeCodesPerSecond\s*=\s*([0-9.eE+-]+)", stage_text, re.MULTILINE)
    return float(match[1]) if match else None
