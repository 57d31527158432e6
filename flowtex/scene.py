"""What to simulate and bake: fluids, where they start, gravity and rotation, obstacles, outputs.

A Scene is plain data. It is built in Python or read from a TOML file with :func:`load_scene`,
and validated before any work starts so a typo costs nothing. Physical quantities are SI. Unless
``meters_per_unit`` is given, the mesh is taken to be one metre across its bounding-box diagonal,
whatever units it was modelled in: the same scene looks the same on a mesh in millimetres or in
metres.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from flowtex.errors import FlowtexError

SOURCE_KINDS = ("top", "sphere", "uv_rect", "mask")
OBSTACLE_KINDS = ("sphere", "box", "mask")
MAP_NAMES = ("color", "stain", "wetness", "mask", "flow", "composite")
DEFAULT_MAPS = ("color", "stain", "wetness")

# Colours handed out to fluids that don't name one: distinct, saturated paint colours (sRGB).
PALETTE = (
    (0.80, 0.08, 0.10),
    (0.10, 0.35, 0.85),
    (0.98, 0.75, 0.10),
    (0.15, 0.65, 0.25),
    (0.55, 0.20, 0.70),
    (0.95, 0.45, 0.10),
    (0.10, 0.70, 0.75),
    (0.90, 0.30, 0.60),
)


@dataclass
class Source:
    """Where a fluid starts.

    Attributes:
        kind: "top": a round patch at the highest part of the mesh with respect to gravity;
            "sphere": the surface inside a 3D sphere; "uv_rect": the surface whose UV lies in a
            rectangle; "mask": the surface whose UV falls on white in a mask image.
        center: Sphere centre [mesh units] (kind "sphere").
        radius: Sphere radius [mesh units] (kind "sphere").
        rect: (u0, v0, u1, v1) in the bake UVs (kind "uv_rect").
        image: Path of a greyscale mask in the bake UVs (kind "mask"); white is fluid.
    """

    kind: Literal["top", "sphere", "uv_rect", "mask"] = "top"
    center: tuple[float, float, float] | None = None
    radius: float | None = None
    rect: tuple[float, float, float, float] | None = None
    image: Path | None = None


@dataclass
class Fluid:
    """One fluid: its colour and physical parameters.

    Attributes:
        name: Shown in reports and used for per-fluid mask file names.
        color: sRGB colour, each channel in [0, 1].
        viscosity: Kinematic viscosity [m^2/s]; 0 is inviscid (no viscosity pass runs).
        stiffness: Multiplier of the default stiffness k of p = k (rho - rho0); the default makes
            the sound speed ten times the fluid's terminal speed, so density stays within a few
            percent of rest. Larger is stiffer and needs smaller time steps.
        rest_density: Rest density rho0 [kg/m^2, areal]; it sets the fluid's mass, which matters
            where fluids of different density meet.
        drag: Friction with the surface underneath [1/s]: a thin film runs down a wall at about
            g / drag. The default, 15/s, runs at about 0.65 m/s.
        share: Relative share of the particle count.
        source: Where the fluid starts.
    """

    name: str = "fluid"
    color: tuple[float, float, float] | None = None
    viscosity: float = 0.0
    stiffness: float = 1.0
    rest_density: float = 1000.0
    drag: float = 15.0
    share: float = 1.0
    source: Source = field(default_factory=Source)


@dataclass
class Rotation:
    """The model turning in the world at a constant rate, as in the paper's scenes.

    Attributes:
        axis: Rotation axis in world space (normalised on use).
        degrees_per_second: Angular speed; positive is counter-clockwise about the axis.
        start: Time [s] at which the turning starts.
    """

    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    degrees_per_second: float = 90.0
    start: float = 0.0


@dataclass
class Obstacle:
    """A region fluid cannot enter.

    Attributes:
        kind: "sphere" or "box" (3D regions in mesh units), or "mask" (white in a UV image).
        center, radius: Sphere.
        lower, upper: Corners of an axis-aligned box.
        image: Greyscale mask in the bake UVs; white is solid.
    """

    kind: Literal["sphere", "box", "mask"] = "sphere"
    center: tuple[float, float, float] | None = None
    radius: float | None = None
    lower: tuple[float, float, float] | None = None
    upper: tuple[float, float, float] | None = None
    image: Path | None = None


@dataclass
class Scene:
    """Everything a bake needs besides the mesh.

    Attributes:
        fluids: The fluids, at least one.
        gravity: Gravity in world space [m/s^2]; the mesh's own axes are the world's until a
            rotation turns it.
        rotation: The model's rotation over time, or None for a fixed model.
        obstacles: Regions the fluid cannot enter.
        particle_count: Number of particles over all fluids.
        coverage: Fraction of the surface area the "top" patches cover at the start.
        meters_per_unit: Metres per mesh unit; None takes the bounding-box diagonal as 1 m.
        frames: Number of frames written.
        fps: Frames per second of the sequence (and of simulated time).
        resolution: Texture width and height [texels].
        maps: Which maps to write, from MAP_NAMES.
        seed: Seed of the particle placement; the same seed gives the same images.
        solver: "neighbor" (exact pairwise sums over hash-grid neighbours) or "field" (the
            paper's field maps in parameter space).
        field_resolution: Side of the field solver's maps [texels].
        dry_time: Time [s] over which wetness fades once the fluid has gone.
        max_substeps: Substeps per frame beyond which the bake stops and names the cause.
    """

    fluids: list[Fluid] = field(default_factory=lambda: [Fluid(name="paint")])
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)
    rotation: Rotation | None = None
    obstacles: list[Obstacle] = field(default_factory=list)
    particle_count: int = 3000
    coverage: float = 0.12
    meters_per_unit: float | None = None
    frames: int = 48
    fps: float = 24.0
    resolution: int = 1024
    maps: tuple[str, ...] = DEFAULT_MAPS
    seed: int = 0
    solver: Literal["neighbor", "field"] = "neighbor"
    field_resolution: int = 256
    dry_time: float = 2.0
    max_substeps: int = 2000

    def fluid_colors(self) -> list[tuple[float, float, float]]:
        """Each fluid's sRGB colour, taking palette colours for fluids that name none."""
        return [f.color if f.color is not None else PALETTE[i % len(PALETTE)] for i, f in enumerate(self.fluids)]

    def validate(self) -> None:
        """Raises FlowtexError naming the first value out of range."""
        _check(len(self.fluids) >= 1, "fluids", "at least one fluid is needed")
        _check(self.particle_count >= 1, "particle_count", "must be at least 1")
        _check(0.0 < self.coverage <= 1.0, "coverage", "must be in (0, 1]")
        _check(self.frames >= 1, "frames", "must be at least 1")
        _check(self.fps > 0, "fps", "must be positive")
        _check(8 <= self.resolution <= 16384, "resolution", "must be between 8 and 16384")
        _check(self.max_substeps >= 1, "max_substeps", "must be at least 1")
        _check(self.solver in ("neighbor", "field"), "solver", "must be neighbor or field")
        _check(16 <= self.field_resolution <= 8192, "field_resolution", "must be between 16 and 8192")
        _check(self.dry_time > 0, "dry_time", "must be positive")
        _check(self.meters_per_unit is None or self.meters_per_unit > 0, "meters_per_unit", "must be positive")
        _check(all(math.isfinite(g) for g in self.gravity), "gravity", "must be three finite numbers")
        for name in self.maps:
            _check(name in MAP_NAMES, "maps", f"unknown map '{name}'; choose from {', '.join(MAP_NAMES)}")
        for i, fluid in enumerate(self.fluids):
            key = f"fluids[{i}]"
            _check(fluid.viscosity >= 0, f"{key}.viscosity", "must be >= 0")
            _check(fluid.stiffness > 0, f"{key}.stiffness", "must be > 0")
            _check(fluid.rest_density > 0, f"{key}.rest_density", "must be > 0")
            _check(fluid.drag >= 0, f"{key}.drag", "must be >= 0")
            _check(fluid.share > 0, f"{key}.share", "must be > 0")
            if fluid.color is not None:
                _check(all(0.0 <= c <= 1.0 for c in fluid.color), f"{key}.color", "channels must be in [0, 1]")
            _validate_source(fluid.source, f"{key}.source")
        for i, obstacle in enumerate(self.obstacles):
            _validate_obstacle(obstacle, f"obstacles[{i}]")


def _check(condition: bool, key: str, problem: str) -> None:
    if not condition:
        raise FlowtexError(f"scene: {key} {problem}")


def _check_sphere(center, radius, key: str) -> None:
    _check(center is not None and len(center) == 3 and radius is not None and radius > 0,
           key, "of kind sphere needs center = [x, y, z] and radius > 0")


def _validate_source(source: Source, key: str) -> None:
    _check(source.kind in SOURCE_KINDS, f"{key}.kind", f"must be one of {', '.join(SOURCE_KINDS)}")
    if source.kind == "sphere":
        _check_sphere(source.center, source.radius, key)
    elif source.kind == "uv_rect":
        _check(source.rect is not None and source.rect[0] < source.rect[2] and source.rect[1] < source.rect[3],
               f"{key}.rect", "must be [u0, v0, u1, v1] with u0 < u1 and v0 < v1")
    elif source.kind == "mask":
        _check(source.image is not None and Path(source.image).is_file(), f"{key}.image", "must name an existing image")


def _validate_obstacle(obstacle: Obstacle, key: str) -> None:
    _check(obstacle.kind in OBSTACLE_KINDS, f"{key}.kind", f"must be one of {', '.join(OBSTACLE_KINDS)}")
    if obstacle.kind == "sphere":
        _check_sphere(obstacle.center, obstacle.radius, key)
    elif obstacle.kind == "box":
        _check(obstacle.lower is not None and obstacle.upper is not None
               and all(a < b for a, b in zip(obstacle.lower, obstacle.upper)),
               key, "of kind box needs lower = [x, y, z] below upper = [x, y, z]")
    else:
        _check(obstacle.image is not None and Path(obstacle.image).is_file(), f"{key}.image", "must name an existing image")


def load_scene(path: str | Path) -> Scene:
    """Reads a scene from a TOML file; paths inside it are relative to the file.

    Raises:
        FlowtexError: The file is missing or not TOML, a key is unknown, or a value has the
            wrong type or is out of range; the message names the key and what is allowed.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FlowtexError(f"{path}: scene file not found; check the path") from None
    except tomllib.TOMLDecodeError as error:
        raise FlowtexError(f"{path}: not valid TOML ({error}); fix the syntax") from None
    scene = _build(Scene, data, "", path.parent)
    scene.validate()
    return scene


_NESTED = {"fluids": Fluid, "source": Source, "rotation": Rotation, "obstacles": Obstacle}


def _build(cls, data: dict[str, Any], prefix: str, base: Path):
    if not isinstance(data, dict):
        raise FlowtexError(f"scene: {prefix.rstrip('.') or 'file'} must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in data.items():
        where = f"{prefix}{key}"
        if key not in fields:
            raise FlowtexError(f"scene: unknown key '{where}'; allowed: {', '.join(fields)}")
        if key in _NESTED:
            nested = _NESTED[key]
            if isinstance(value, list):
                values[key] = [_build(nested, item, f"{where}[{i}].", base) for i, item in enumerate(value)]
            else:
                values[key] = _build(nested, value, f"{where}.", base)
        elif key == "image":
            values[key] = base / str(value)
        else:
            values[key] = _coerce(value, fields[key].default, where)
    return cls(**values)


def _coerce(value, default, where: str):
    """Checks a value against the type of its field's default, turning lists into tuples."""
    if isinstance(value, list):
        if not all(isinstance(v, (int, float, str)) and not isinstance(v, bool) for v in value):
            raise FlowtexError(f"scene: {where} must be a list of numbers or names")
        return tuple(float(v) if isinstance(v, int) and not isinstance(default, tuple) else v for v in value)
    if isinstance(default, bool) or isinstance(value, bool):
        if not isinstance(value, bool) or not isinstance(default, bool):
            raise FlowtexError(f"scene: {where} has the wrong type ({type(value).__name__})")
        return value
    if isinstance(default, float) and isinstance(value, (int, float)):
        return float(value)
    if isinstance(default, int) and isinstance(value, int):
        return value
    if isinstance(value, str) and (default is None or isinstance(default, str)):
        return value
    if default is None and isinstance(value, (int, float)):
        return float(value)
    raise FlowtexError(f"scene: {where} has the wrong type ({type(value).__name__})")
