"""The declared field types of the scene's data classes, and their checks.

Every field of a scene data class declares its type and allowed range once, with ``_declare``;
:meth:`flowtex.scene.Scene.validate` checks a scene built in Python against those declarations and
:func:`flowtex.scene_file.load_scene` reads a TOML file by them (``_from_toml``), so both are held
to the same rules. A failed check raises ``_Invalid`` with the key where the value sits, which the
callers turn into a one-line message (with the file's line number when there is a file).
"""

from __future__ import annotations

import datetime
import difflib
import math
import numbers
import os
import re
from dataclasses import MISSING, field, fields
from pathlib import Path
from typing import Any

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


class WholeOrAuto(Whole):
    """A whole number in [low, high], or the string "auto" (chosen when the run starts)."""

    def __init__(self, low: int | None = None, high: int | None = None):
        super().__init__(low, high)
        self.expected = f'"auto" or {self.expected}'

    def from_toml(self, value, key, base):
        return value if value == "auto" else super().from_toml(value, key, base)

    def check(self, value, key):
        if value != "auto":
            super().check(value, key)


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


class ChoiceByName(_Type):
    """A table from names out of a few to choices out of a few: ``{height = "exr"}``."""

    def __init__(self, names: tuple[str, ...], choices: tuple[str, ...]):
        self.names, self.choice = names, Choice(choices)
        self.expected = f"a table of names from {', '.join(names)}, each = {self.choice.expected}"

    def from_toml(self, value, key, base):
        if not isinstance(value, dict):
            raise self.wrong_type(value, key)
        return dict(value)

    def check(self, value, key):
        if not isinstance(value, dict):
            raise self.wrong_type(value, key)
        for name, choice in value.items():
            if name not in self.names:
                raise _Invalid(key, f"names unknown key {_show(name)}; choose from {', '.join(self.names)}"
                               f"{_did_you_mean(str(name), self.names)}", value)
            self.choice.check(choice, (*key, name))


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
    """An existing image file; a relative path in a scene file is relative to that file. With
    ``udim``, a name with ``<UDIM>`` in it is a UDIM set instead: at least one tile's file (the
    four-digit tile number in its place) must be there, and each one an image."""

    def __init__(self, udim: bool = False):
        self.udim = udim
        self.expected = "the path of an image file (PNG, JPEG, ...), relative to the scene file" + (
            ", or of a UDIM set (name.<UDIM>.png)" if udim else "")

    def from_toml(self, value, key, base):
        if not isinstance(value, str):
            raise self.wrong_type(value, key)
        return base / value

    def check(self, value, key):
        if not isinstance(value, (str, os.PathLike)):
            raise self.wrong_type(value, key)
        from flowtex.udim import TILE_TOKEN, tile_files

        path = Path(value)
        try:
            resolved = path.absolute()
            udim_set = self.udim and TILE_TOKEN in path.name
            files = list(tile_files(path).values()) if udim_set else [path]
            exists = bool(files) and all(file.is_file() for file in files)
        except (OSError, ValueError) as error:  # embedded NUL, a name too long, ...
            raise _Invalid(key, f"is not a usable path ({_printable(str(error))})", value) from None
        if not exists:
            what = "a UDIM set with no tiles' files" if udim_set else "a missing file"
            raise _Invalid(key, f"names {what}: {_printable(str(resolved))}; check the path (a scene "
                           "file's paths start at its folder)", value)
        for file in files:
            _verify_image(file, key, value)


def _verify_image(path: Path, key, value) -> None:
    from PIL import Image

    try:
        with Image.open(path) as image:
            image.verify()
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as error:
        raise _Invalid(key, f"is not an image Pillow can read ({_printable(f'{path.absolute()}: {error}')})",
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


def value_problem(owner: type, name: str, value: Any) -> str | None:
    """What is wrong with ``value`` as the field ``name`` of ``owner`` (Scene, Fluid, ...), as
    "is out of range; must be in [8, 32768]", or None when it is allowed: the same declaration
    the scene checks, for a caller that names the value its own way (the CLI names its option)."""
    declared = next(f.metadata["type"] for f in fields(owner) if f.name == name)
    try:
        declared.check(value, (name,))
    except _Invalid as problem:
        return problem.problem
    return None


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
