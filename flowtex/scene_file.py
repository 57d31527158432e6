"""Reading a scene from a TOML file, with the file's line number in every message.

tomllib gives values but no positions, so a small scan of the text maps every key to its line
(:func:`_key_lines`); a value that fails its declared check (:mod:`flowtex.schema`) is reported
as ``scene.toml:12: fluids[1].viscosity = -1 is out of range; must be in [0, 10000]``.
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from pathlib import Path
from typing import Any

from flowtex.errors import FlowtexError
from flowtex.scene import Scene, paint
from flowtex.schema import Key, _check_fields, _from_toml, _Invalid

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
        if "fluids" not in data:
            scene.fluids = [paint()]  # the default scene's paint, as `flowtex bake mesh.obj` runs it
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
