"""What to simulate and bake: fluids, where they start, gravity and rotation, obstacles, outputs.

A Scene is plain data. It is built in Python or read from a TOML file with :func:`load_scene`,
and validated before any work starts so a typo costs nothing. Physical quantities are SI. Unless
``meters_per_unit`` is given, the mesh is taken to be one metre across its bounding-box diagonal,
whatever units it was modelled in: the same scene looks the same on a mesh in millimetres or in
metres.

Every field declares its type and allowed range once (``_declare`` below); both
:meth:`Scene.validate` and :func:`load_scene` read those declarations, so a scene built in Python
and one read from a file are held to the same rules. ``docs/SCENE.md`` lists them.
"""

from __future__ import annotations

import datetime
import difflib
import json
import math
import numbers
import os
import re
import tomllib
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from flowtex.errors import FlowtexError

SOURCE_KINDS = ("top", "sphere", "uv_rect", "mask")
OBSTACLE_KINDS = ("sphere", "box", "mask")
MAP_NAMES = ("color", "stain", "wetness", "mask", "flow", "composite")
DEFAULT_MAPS = ("color", "stain", "wetness")
SOLVERS = ("neighbor", "field")

# Texels are numbered in int32 (texels.py), so width * height must stay below 2^31.
MAX_RESOLUTION = 32768
# Each fluid adds a dye channel to every texel; beyond a few dozen the colours no longer tell apart.
MAX_FLUIDS = 64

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


# ---------------------------------------------------------------- field types

Key = tuple[str | int, ...]
"""Where a value sits in a scene: ("fluids", 1, "viscosity") is ``fluids[1].viscosity``."""


class _Invalid(Exception):
    """A scene value that breaks its declaration; turned into a FlowtexError by the caller,
    which knows whether to say ``scene:`` or ``file.toml:12:``."""

    def __init__(self, key: Key, problem: str, value: Any = MISSING):
        super().__init__(problem)
        self.key = key
        self.problem = problem
        self.value = value

    def message(self, shown_value: Any = MISSING) -> str:
        value = self.value if shown_value is MISSING else shown_value
        if value is MISSING:
            return f"{key_text(self.key)} {self.problem}"
        return f"{key_text(self.key)} = {_show(value)} {self.problem}"


class _UnknownKey(_Invalid):
    def message(self, shown_value: Any = MISSING) -> str:
        return self.problem


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def key_text(key: Key) -> str:
    """``("fluids", 1, "viscosity")`` as ``fluids[1].viscosity``; other keys quoted as TOML quotes them."""
    text = ""
    for part in key:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            name = part if _BARE_KEY.fullmatch(part) else _show(part)
            text += f".{name}" if text else name
    return text or "the scene"


def _range_text(low, high, low_open: bool, high_open: bool, whole: bool) -> str:
    low, high = (None if x is None else (f"{x}" if whole else _number(x)) for x in (low, high))
    if low is not None and high is not None:
        if whole and not low_open and not high_open:
            return f"between {low} and {high}"
        return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low}"
    if high is not None:
        return f"{'<' if high_open else '<='} {high}"
    return "finite"


def _number(x: float) -> str:
    """A bound as people write it: 0, 0.5, 1e6."""
    return f"{x:g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


class _Type:
    """How one field is read from TOML and checked; subclasses declare one type each."""

    expected: str = "a value"

    def from_toml(self, value: Any, key: Key, base: Path) -> Any:
        """The Python value of a TOML value; raises _Invalid when its TOML type is wrong."""
        return value

    def check(self, value: Any, key: Key) -> None:
        """Raises _Invalid when a Python value has the wrong type or is out of range."""

    def wrong_type(self, value: Any, key: Key) -> _Invalid:
        return _Invalid(key, f"has the wrong type ({_type_name(value)}); must be {self.expected}", value)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_whole(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _as_float(value: numbers.Real) -> float:
    """``float(value)``, infinite for whole numbers too large for a float (TOML allows any size)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


class Whole(_Type):
    """A whole number in [low, high]."""

    def __init__(self, low: int | None = None, high: int | None = None):
        self.low, self.high = low, high
        self.range = _range_text(low, high, False, False, whole=True)
        self.expected = f"a whole number {self.range}"

    def from_toml(self, value, key, base):
        if not _is_whole(value):
            raise self.wrong_type(value, key)
        return value

    def check(self, value, key):
        if not _is_whole(value):
            raise self.wrong_type(value, key)
        if (self.low is not None and value < self.low) or (self.high is not None and value > self.high):
            raise _Invalid(key, f"is out of range; must be {self.range}", value)


class Real(_Type):
    """A finite number in a range; ``low_open``/``high_open`` exclude the ends."""

    def __init__(self, low: float | None = None, high: float | None = None, *, low_open: bool = False,
                 high_open: bool = False):
        self.low, self.high, self.low_open, self.high_open = low, high, low_open, high_open
        self.range = _range_text(low, high, low_open, high_open, whole=False)
        self.expected = "a finite number" if self.range == "finite" else f"a number {self.range}"

    def from_toml(self, value, key, base):
        if not _is_real(value):
            raise self.wrong_type(value, key)
        return _as_float(value)

    def contains(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or (value < self.high if self.high_open else value <= self.high)

    def check(self, value, key):
        if not _is_real(value):
            raise self.wrong_type(value, key)
        if not self.contains(_as_float(value)):
            raise _Invalid(key, f"is out of range; must be {self.range}", value)


class Numbers(_Type):
    """A fixed number of finite numbers, each in a range: a vector, a colour, a rectangle."""

    def __init__(self, count: int, shape: str, each: Real | None = None):
        self.count, self.shape = count, shape
        self.each = each if each is not None else Real()
        limits = "" if self.each.range == "finite" else f", each {self.each.range}"
        self.expected = f"an array of {count} numbers, {shape}{limits}"

    def from_toml(self, value, key, base):
        if not isinstance(value, list) or len(value) != self.count or not all(_is_real(v) for v in value):
            raise self.wrong_type(value, key)
        return tuple(_as_float(v) for v in value)

    def check(self, value, key):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != self.count \
                or not all(_is_real(v) for v in value):
            raise self.wrong_type(value, key)
        if not all(self.each.contains(_as_float(v)) for v in value):
            raise _Invalid(key, f"is out of range; each number must be {self.each.range}", value)


class Choice(_Type):
    """One name out of a few."""

    def __init__(self, choices: tuple[str, ...]):
        self.choices = choices
        self.expected = "one of " + ", ".join(choices)

    def from_toml(self, value, key, base):
        if not isinstance(value, str):
            raise self.wrong_type(value, key)
        return value

    def check(self, value, key):
        if not isinstance(value, str):
            raise self.wrong_type(value, key)
        if value not in self.choices:
            raise _Invalid(key, f"is not allowed; must be {self.expected}{_did_you_mean(value, self.choices)}", value)


class Names(_Type):
    """A list of distinct names, each out of a few."""

    def __init__(self, choices: tuple[str, ...], *, min_count: int = 1):
        self.choices, self.min_count = choices, min_count
        self.expected = "an array of names from " + ", ".join(choices)

    def from_toml(self, value, key, base):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.wrong_type(value, key)
        return tuple(value)

    def check(self, value, key):
        if isinstance(value, str) or not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise self.wrong_type(value, key)
        for name in value:
            if name not in self.choices:
                raise _Invalid(key, f"lists unknown name {_show(name)}; choose from {', '.join(self.choices)}"
                               f"{_did_you_mean(name, self.choices)}", value)
        if len(set(value)) != len(value):
            twice = next(name for name in value if value.count(name) > 1)
            raise _Invalid(key, f"lists {_show(twice)} twice; list each once", value)
        if len(value) < self.min_count:
            raise _Invalid(key, f"is empty; list at least one of {', '.join(self.choices)}", value)


class Label(_Type):
    """A short name that is safe in a file name (fluid names name the mask images)."""

    pattern = re.compile(r"[^\W_][\w .+-]{0,63}")
    expected = "a name of 1 to 64 letters, digits, spaces or _ . + -, starting with a letter or digit"

    def from_toml(self, value, key, base):
        if not isinstance(value, str):
            raise self.wrong_type(value, key)
        return value

    def check(self, value, key):
        if not isinstance(value, str):
            raise self.wrong_type(value, key)
        if not self.pattern.fullmatch(value) or value != value.strip():
            raise _Invalid(key, f"is not allowed; must be {self.expected}", value)


class ImageFile(_Type):
    """An existing image file; a relative path in a scene file is relative to that file."""

    expected = "the path of an image file (PNG, JPEG, ...), relative to the scene file"

    def from_toml(self, value, key, base):
        if not isinstance(value, str):
            raise self.wrong_type(value, key)
        return base / value

    def check(self, value, key):
        if not isinstance(value, (str, os.PathLike)):
            raise self.wrong_type(value, key)
        from PIL import Image

        path = Path(value)
        try:
            resolved = path.absolute()
            exists = path.is_file()
        except (OSError, ValueError) as error:  # embedded NUL, a name too long, ...
            raise _Invalid(key, f"is not a usable path ({_printable(str(error))})", value) from None
        if not exists:
            raise _Invalid(key, f"names a missing file: {_printable(str(resolved))}; check the path (a scene "
                           "file's paths start at its folder)", value)
        try:
            with Image.open(path) as image:
                image.verify()
        except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as error:
            raise _Invalid(key, f"is not an image Pillow can read ({_printable(f'{resolved}: {error}')})",
                           value) from None


class Maybe(_Type):
    """Another type, or None (a key left out of the file)."""

    def __init__(self, inner: _Type):
        self.inner = inner
        self.expected = inner.expected

    def from_toml(self, value, key, base):
        return self.inner.from_toml(value, key, base)

    def check(self, value, key):
        if value is not None:
            self.inner.check(value, key)


class Table(_Type):
    """A nested dataclass: ``[rotation]`` in a file."""

    def __init__(self, cls: type, header: str):
        self.cls = cls
        self.expected = f"a table ({header})"

    def from_toml(self, value, key, base):
        if not isinstance(value, dict):
            raise self.wrong_type(value, key)
        return _from_toml(self.cls, value, key, base)

    def check(self, value, key):
        if not isinstance(value, self.cls):
            raise self.wrong_type(value, key)
        _check_fields(value, key)


class Tables(_Type):
    """A list of nested dataclasses: ``[[fluids]]`` blocks in a file."""

    def __init__(self, cls: type, header: str, *, min_count: int = 0, max_count: int | None = None):
        self.cls, self.header, self.min_count, self.max_count = cls, header, min_count, max_count
        self.expected = f"an array of tables ({header} blocks)"

    def from_toml(self, value, key, base):
        if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
            raise self.wrong_type(value, key)
        return [_from_toml(self.cls, item, (*key, i), base) for i, item in enumerate(value)]

    def check(self, value, key):
        if not isinstance(value, (list, tuple)):
            raise self.wrong_type(value, key)
        if len(value) < self.min_count:
            raise _Invalid(key, f"needs at least {self.min_count} {self.header} block{'s' * (self.min_count > 1)}")
        if self.max_count is not None and len(value) > self.max_count:
            raise _Invalid(key, f"has {len(value)} entries; at most {self.max_count} are allowed")
        for i, item in enumerate(value):
            if not isinstance(item, self.cls):
                raise self.wrong_type(item, (*key, i))
            _check_fields(item, (*key, i))


def _declare(field_type: _Type, default: Any = MISSING, *, factory: Any = MISSING):
    """A dataclass field with its type declaration."""
    return field(default=default, default_factory=factory, metadata={"type": field_type})


def _check_fields(obj: Any, key: Key) -> None:
    """Checks every declared field of ``obj``, then the rules that tie its fields together."""
    for f in fields(obj):
        f.metadata["type"].check(getattr(obj, f.name), (*key, f.name))
    check_together = getattr(obj, "_check_together", None)
    if check_together is not None:
        check_together(key)


def _require_kind_fields(obj: Any, key: Key, needs: dict[str, tuple[str, ...]], what: str) -> None:
    """A source or obstacle has the fields its kind needs, and none that only another kind uses."""
    for name in needs[obj.kind]:
        if getattr(obj, name) is None:
            raise _Invalid((*key, name), f"is missing; {what} of kind '{obj.kind}' needs "
                           f"{_needs_text(needs[obj.kind])}")
    for name in sorted({n for names in needs.values() for n in names} - set(needs[obj.kind])):
        if getattr(obj, name) is not None:
            users = [kind for kind, names in needs.items() if name in names]
            raise _Invalid((*key, name), f"is not used by {what} of kind '{obj.kind}' (only by kind "
                           f"{' or '.join(users)}); remove it or change kind", getattr(obj, name))


_NEEDS_TEXT = {"center": "center = [x, y, z]", "radius": "radius > 0", "rect": "rect = [u0, v0, u1, v1]",
               "image": "image = \"mask.png\"", "lower": "lower = [x, y, z]", "upper": "upper = [x, y, z]"}


def _needs_text(names: tuple[str, ...]) -> str:
    return " and ".join(_NEEDS_TEXT[n] for n in names)


# ---------------------------------------------------------------- the scene


@dataclass
class Source:
    """Where a fluid starts.

    Attributes:
        kind: "top": a round patch at the highest part of the mesh with respect to gravity;
            "sphere": the surface inside a 3D sphere; "uv_rect": the surface whose UV lies in a
            rectangle; "mask": the surface whose UV falls on white in a mask image.
        center: Sphere centre [mesh units] (kind "sphere").
        radius: Sphere radius [mesh units] (kind "sphere").
        rect: (u0, v0, u1, v1) in the bake UVs, u0 < u1 and v0 < v1 (kind "uv_rect").
        image: Path of a greyscale mask in the bake UVs (kind "mask"); white is fluid.
    """

    kind: Literal["top", "sphere", "uv_rect", "mask"] = _declare(Choice(SOURCE_KINDS), "top")
    center: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    radius: float | None = _declare(Maybe(Real(0.0, low_open=True)), None)
    rect: tuple[float, float, float, float] | None = _declare(Maybe(Numbers(4, "[u0, v0, u1, v1]")), None)
    image: Path | None = _declare(Maybe(ImageFile()), None)

    _NEEDS = {"top": (), "sphere": ("center", "radius"), "uv_rect": ("rect",), "mask": ("image",)}

    def _check_together(self, key: Key) -> None:
        _require_kind_fields(self, key, self._NEEDS, "a source")
        if self.kind == "uv_rect" and not (self.rect[0] < self.rect[2] and self.rect[1] < self.rect[3]):
            raise _Invalid((*key, "rect"), "is not allowed; must be [u0, v0, u1, v1] with u0 < u1 and v0 < v1",
                           self.rect)


@dataclass
class Fluid:
    """One fluid: its colour and physical parameters.

    Attributes:
        name: Shown in reports and used for per-fluid mask file names; distinct per fluid.
        color: sRGB colour, each channel in [0, 1]; None takes the next palette colour.
        viscosity: Kinematic viscosity [m^2/s]; 0 is inviscid (no viscosity pass runs).
        stiffness: Multiplier of the default stiffness k of p = k (rho - rho0); the default makes
            the sound speed six times the fluid's terminal speed, so density stays within a few
            percent of rest. Larger is stiffer and needs smaller time steps.
        rest_density: Rest density rho0 [kg/m^2, areal]; it sets the fluid's mass, which matters
            where fluids of different density meet.
        drag: Friction with the surface underneath [1/s]: a thin film runs down a wall at about
            g / drag. The default, 15/s, runs at about 0.65 m/s.
        share: Relative share of the particle count.
        source: Where the fluid starts.
    """

    name: str = _declare(Label(), "fluid")
    color: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[r, g, b]", Real(0.0, 1.0))), None)
    viscosity: float = _declare(Real(0.0, 1.0e4), 0.0)
    stiffness: float = _declare(Real(0.0, 1.0e6, low_open=True), 1.0)
    rest_density: float = _declare(Real(0.0, 1.0e6, low_open=True), 1000.0)
    drag: float = _declare(Real(0.0, 1.0e6), 15.0)
    share: float = _declare(Real(0.0, 1.0e6, low_open=True), 1.0)
    source: Source = _declare(Table(Source, "[fluids.source]"), factory=Source)


@dataclass
class Rotation:
    """The model turning in the world at a constant rate, as in the paper's scenes.

    Attributes:
        axis: Rotation axis in world space (normalised on use; not zero).
        degrees_per_second: Angular speed; positive is counter-clockwise about the axis.
        start: Time [s] at which the turning starts.
    """

    axis: tuple[float, float, float] = _declare(Numbers(3, "[x, y, z]"), (0.0, 0.0, 1.0))
    degrees_per_second: float = _declare(Real(-36000.0, 36000.0), 90.0)
    start: float = _declare(Real(0.0), 0.0)

    def _check_together(self, key: Key) -> None:
        if math.hypot(*self.axis) == 0.0:
            raise _Invalid((*key, "axis"), "is not allowed; the axis must not be zero", self.axis)


@dataclass
class Obstacle:
    """A region fluid cannot enter.

    Attributes:
        kind: "sphere" or "box" (3D regions in mesh units), or "mask" (white in a UV image).
        center, radius: Sphere.
        lower, upper: Corners of an axis-aligned box, lower below upper on every axis.
        image: Greyscale mask in the bake UVs; white is solid.
    """

    kind: Literal["sphere", "box", "mask"] = _declare(Choice(OBSTACLE_KINDS), "sphere")
    center: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    radius: float | None = _declare(Maybe(Real(0.0, low_open=True)), None)
    lower: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    upper: tuple[float, float, float] | None = _declare(Maybe(Numbers(3, "[x, y, z]")), None)
    image: Path | None = _declare(Maybe(ImageFile()), None)

    _NEEDS = {"sphere": ("center", "radius"), "box": ("lower", "upper"), "mask": ("image",)}

    def _check_together(self, key: Key) -> None:
        _require_kind_fields(self, key, self._NEEDS, "an obstacle")
        if self.kind == "box" and not all(a < b for a, b in zip(self.lower, self.upper)):
            raise _Invalid((*key, "upper"), f"is not allowed; it must lie above lower = {_show(self.lower)} "
                           "on every axis", self.upper)


@dataclass
class Scene:
    """Everything a bake needs besides the mesh.

    Attributes:
        fluids: The fluids, 1 to 64, with distinct names.
        gravity: Gravity in world space [m/s^2]; the mesh's own axes are the world's until a
            rotation turns it.
        rotation: The model's rotation over time, or None for a fixed model.
        obstacles: Regions the fluid cannot enter.
        particle_count: Number of particles over all fluids.
        coverage: Fraction of the surface area the "top" patches cover at the start.
        meters_per_unit: Metres per mesh unit; None takes the bounding-box diagonal as 1 m.
        frames: Number of frames written.
        fps: Frames per second of the sequence (and of simulated time).
        resolution: Texture width and height [texels], 8 to 32768.
        maps: Which maps to write, from MAP_NAMES.
        seed: Seed of the particle placement; the same seed gives the same images.
        solver: "neighbor" (exact pairwise sums over hash-grid neighbours) or "field" (the
            paper's field maps in parameter space).
        field_resolution: Side of the field solver's maps [texels].
        dry_time: Time [s] over which wetness fades once the fluid has gone.
        max_substeps: Substeps per frame beyond which the bake stops and names the cause.
        time_step_factor: Scales the stable time step the simulation plans (1 is the default;
            below 1 is more accurate and slower, for accuracy studies; above 1 may be unstable).
    """

    fluids: list[Fluid] = _declare(Tables(Fluid, "[[fluids]]", min_count=1, max_count=MAX_FLUIDS),
                                   factory=lambda: [Fluid(name="paint")])
    gravity: tuple[float, float, float] = _declare(Numbers(3, "[x, y, z]", Real(-1.0e8, 1.0e8)), (0.0, -9.81, 0.0))
    rotation: Rotation | None = _declare(Maybe(Table(Rotation, "[rotation]")), None)
    obstacles: list[Obstacle] = _declare(Tables(Obstacle, "[[obstacles]]"), factory=list)
    particle_count: int = _declare(Whole(1, 2**31 - 1), 3000)
    coverage: float = _declare(Real(0.0, 1.0, low_open=True), 0.12)
    meters_per_unit: float | None = _declare(Maybe(Real(0.0, 1.0e6, low_open=True)), None)
    frames: int = _declare(Whole(1, 100_000), 48)
    fps: float = _declare(Real(0.0, 1000.0, low_open=True), 24.0)
    resolution: int = _declare(Whole(8, MAX_RESOLUTION), 1024)
    maps: tuple[str, ...] = _declare(Names(MAP_NAMES), DEFAULT_MAPS)
    seed: int = _declare(Whole(0, 2**63 - 1), 0)
    solver: Literal["neighbor", "field"] = _declare(Choice(SOLVERS), "neighbor")
    field_resolution: int = _declare(Whole(16, 8192), 256)
    dry_time: float = _declare(Real(0.0, 1.0e6, low_open=True), 2.0)
    max_substeps: int = _declare(Whole(1, 1_000_000), 2000)
    time_step_factor: float = _declare(Real(0.0, 10.0, low_open=True), 1.0)

    def fluid_colors(self) -> list[tuple[float, float, float]]:
        """Each fluid's sRGB colour, taking palette colours for fluids that name none."""
        return [f.color if f.color is not None else PALETTE[i % len(PALETTE)] for i, f in enumerate(self.fluids)]

    def validate(self) -> None:
        """Checks every value against its declaration.

        Raises:
            FlowtexError: The first value of the wrong type or out of range, as
                ``scene: fluids[1].viscosity = -1.0 is out of range; must be in [0.0, 100.0]``.
        """
        try:
            _check_fields(self, ())
        except _Invalid as problem:
            raise FlowtexError(f"scene: {problem.message()}") from None

    def _check_together(self, key: Key) -> None:
        seen: dict[str, int] = {}
        for i, fluid in enumerate(self.fluids):
            if fluid.name in seen:
                raise _Invalid(("fluids", i, "name"), f"is already the name of fluids[{seen[fluid.name]}]; "
                               "give each fluid its own name (it names the fluid's mask images)", fluid.name)
            seen[fluid.name] = i


# ---------------------------------------------------------------- scene files


def load_scene(path: str | os.PathLike) -> Scene:
    """Reads a scene from a TOML file; paths inside it are relative to the file.

    Raises:
        FlowtexError: The file is missing, unreadable or not TOML, a key is unknown, or a value
            has the wrong type or is out of range. The message starts with the file and line and
            names the key and what is allowed: ``scene.toml:12: fluids[1].viscosity = -1 is out
            of range; must be in [0.0, 100.0]``.
    """
    path = Path(path)
    text = _read_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise FlowtexError(_syntax_message(path, text, error)) from None
    except ValueError as error:  # a whole number of more digits than Python converts
        raise FlowtexError(f"{path}: not valid TOML ({error}); fix the number") from None
    except RecursionError:
        raise FlowtexError(f"{path}: not valid TOML (arrays or tables nested too deeply); fix the syntax") from None
    try:
        scene = _from_toml(Scene, data, (), path.parent)
        _check_fields(scene, ())
    except _Invalid as problem:
        line = _line_of(_key_lines(text), problem.key)
        where = f"{path}:{line}" if line is not None else str(path)
        raise FlowtexError(f"{where}: {problem.message(_toml_value(data, problem.key, problem.value))}") from None
    return scene


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FlowtexError(f"{path}: scene file not found; check the path") from None
    except IsADirectoryError:
        raise FlowtexError(f"{path}: is a folder; pass the scene file itself") from None
    except UnicodeDecodeError as error:
        raise FlowtexError(f"{path}: is not UTF-8 text (byte {error.start}); save the scene as UTF-8 TOML") from None
    except OSError as error:
        raise FlowtexError(f"{path}: cannot read the scene file ({error.strerror}); check its permissions") from None


def _syntax_message(path: Path, text: str, error: tomllib.TOMLDecodeError) -> str:
    message = str(error)
    found = re.search(r"\s*\(at line (\d+), column (\d+)\)$", message)
    if found:
        line, detail = found.group(1), f"{message[:found.start()]} at column {found.group(2)}"
    elif message.endswith("(at end of document)"):
        line, detail = str(max(1, len(text.splitlines()))), message.replace("(at end of document)", "at the end")
    else:
        line, detail = None, message
    where = f"{path}:{line}" if line else str(path)
    return f"{where}: not valid TOML ({detail.strip()}); fix the syntax"


def _from_toml(cls: type, table: dict[str, Any], key: Key, base: Path):
    """Builds ``cls`` from a TOML table, reading each value by its field's declared type."""
    declared = {f.name: f.metadata["type"] for f in fields(cls)}
    values = {}
    for name, value in table.items():
        if name not in declared:
            where = key_text((*key, name))
            raise _UnknownKey((*key, name), f"unknown key '{where}'; allowed: {', '.join(declared)}"
                              f"{_did_you_mean(name, tuple(declared))}")
        values[name] = declared[name].from_toml(value, (*key, name), base)
    return cls(**values)


def _toml_value(data: Any, key: Key, fallback: Any) -> Any:
    """The value at ``key`` as the file wrote it (``-1`` rather than ``-1.0``), else ``fallback``."""
    for part in key:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return fallback
    return data


# The line of a key. tomllib gives no positions, so a small scan of the text maps each table
# header ([a.b], [[a]]) and each `key =` line to its line number, counting array-of-tables blocks
# so that the second [[fluids]] block's viscosity is ("fluids", 1, "viscosity").

_KEY_PART = re.compile(r"""\s*(?:"((?:[^"\\]|\\.)*)"|'([^']*)'|([A-Za-z0-9_-]+))\s*""")


def _parse_dotted_key(text: str, start: int) -> tuple[list[str], int]:
    """The parts of a dotted key starting at ``start``, and where it ends; ([], start) if none."""
    parts, position = [], start
    while True:
        match = _KEY_PART.match(text, position)
        if not match or match.end() == position:
            return [], start
        basic, literal, bare = match.groups()
        if basic is not None:
            try:
                basic = json.loads(f'"{basic}"')
            except ValueError:
                pass
        parts.append(next(p for p in (basic, literal, bare) if p is not None))
        position = match.end()
        if position < len(text) and text[position] == ".":
            position += 1
            continue
        return parts, position


def _scan_value(text: str, depth: int, string: str | None) -> tuple[int, str | None]:
    """Bracket depth and open multi-line string after reading ``text``, ignoring strings and comments."""
    i = 0
    while i < len(text):
        if string is not None:
            end = text.find(string, i)
            if end < 0:
                return depth, string
            i, string = end + 3, None
            continue
        char = text[i]
        if char == "#":
            break
        if text.startswith('"""', i) or text.startswith("'''", i):
            string = text[i:i + 3]
            i += 3
            continue
        if char in "\"'":
            end = i + 1
            while end < len(text) and text[end] != char:
                end += 2 if char == '"' and text[end] == "\\" else 1
            i = end + 1
            continue
        if char in "[{":
            depth += 1
        elif char in "]}":
            depth -= 1
        i += 1
    return max(depth, 0), string


def _key_lines(text: str) -> dict[Key, int]:
    """Line number (from 1) of every table header and ``key =`` line of a TOML text."""
    lines: dict[Key, int] = {}
    blocks: dict[Key, int] = {}  # array of tables -> how many of its [[...]] blocks so far
    table: Key = ()
    depth, string = 0, None

    def resolve(parts: list[str]) -> Key:
        path: Key = ()
        for part in parts:
            path = (*path, part)
            if path in blocks:
                path = (*path, blocks[path] - 1)
        return path

    for number, line in enumerate(text.splitlines(), start=1):
        if depth or string:
            depth, string = _scan_value(line, depth, string)
            continue
        stripped = line.lstrip()
        offset = len(line) - len(stripped)
        if stripped.startswith("[["):
            parts, end = _parse_dotted_key(line, offset + 2)
            if parts:
                array = (*resolve(parts[:-1]), parts[-1])
                blocks[array] = blocks.get(array, 0) + 1
                table = (*array, blocks[array] - 1)
                lines.setdefault(array, number)
                lines[table] = number
        elif stripped.startswith("["):
            parts, end = _parse_dotted_key(line, offset + 1)
            if parts:
                table = resolve(parts)
                lines.setdefault(table, number)
        elif stripped and not stripped.startswith("#"):
            parts, end = _parse_dotted_key(line, offset)
            if parts and line[end:end + 1] == "=":
                for count in range(1, len(parts) + 1):
                    lines.setdefault((*table, *parts[:count]), number)
                depth, string = _scan_value(line[end + 1:], 0, None)
    return lines


def _line_of(lines: dict[Key, int], key: Key) -> int | None:
    """The line of ``key``, or of the nearest enclosing key or table the scan found."""
    for length in range(len(key), 0, -1):
        if key[:length] in lines:
            return lines[key[:length]]
    return None


# ---------------------------------------------------------------- message helpers


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, str):
        return "a string"
    if _is_whole(value):
        return "a whole number"
    if _is_real(value):
        return "a number"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (list, tuple)):
        return f"an array of {len(value)}"
    if isinstance(value, (datetime.date, datetime.time)):
        return "a date or time"
    return type(value).__name__


def _show(value: Any, limit: int = 60) -> str:
    """A value the way a TOML file writes it, cut short when long."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (str, os.PathLike)):
        text = f'"{_printable(os.fspath(value))}"'
    elif isinstance(value, float):
        text = "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(_show(v, limit) for v in value) + "]"
    elif isinstance(value, dict):
        text = "{" + ", ".join(f"{key_text((k,))} = {_show(v, limit)}" for k, v in value.items()) + "}"
    elif isinstance(value, (datetime.date, datetime.time)):
        text = value.isoformat()
    elif _is_whole(value):
        try:
            text = str(int(value))
        except ValueError:  # more digits than Python prints
            text = f"<a whole number of {int(value).bit_length()} bits>"
    elif _is_real(value):
        text = repr(float(value))
    else:
        text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _printable(text: str) -> str:
    """``text`` with quotes, backslashes and anything unprintable (newlines too) escaped, as in TOML."""
    return "".join(
        "\\" + c if c in '"\\' else c if c.isprintable() else f"\\u{ord(c):04x}" if ord(c) < 0x10000
        else f"\\U{ord(c):08x}" for c in text
    )


def _did_you_mean(name: str, allowed: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(name, allowed, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""
