"""Loading platforms from TOML presets or files, with one-line error messages.

Whatever is wrong with a platform file, the user gets one line naming the file and the field, and
the command line exits with status 2 (it maps :class:`~magman.errors.ConfigError` to that). So the
loader turns every way a file can be unreadable into a ``ConfigError`` before anything else sees
it: a directory or a device instead of a file, a file that cannot be read, one larger than a
platform file can be (:data:`MAX_FILE_BYTES`), bytes that are not UTF-8, text that is not TOML
(including nesting so deep that the parser itself gives up), and data nested deeper or with longer
arrays than any platform has (:data:`MAX_DEPTH`, :data:`MAX_ARRAY_ITEMS`), which would otherwise
reach the validator and its error message whole. Validation errors become
``field = value: what is allowed`` with the dotted field name and the value shortened to one line.
"""

from __future__ import annotations

import reprlib
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from magman.errors import ConfigError

from .models import Platform

PRESET_PACKAGE = "magman.config.presets"
MAX_FILE_BYTES = 1 << 20
"""Largest platform file read (1 MiB; the presets are about 1.5 kB)."""
MAX_DEPTH = 8
"""Deepest nesting of tables and arrays accepted (a platform needs 4: camera.K[i][j])."""
MAX_ARRAY_ITEMS = 256
"""Longest array accepted (a platform's longest is balls, at most 16)."""

_short = reprlib.Repr()
_short.maxstring = 60
_short.maxother = 60
_short.maxlong = 40
_short.maxlist = _short.maxtuple = _short.maxdict = 6
_short.maxlevel = 3


def preset_names() -> list[str]:
    """Names of the bundled presets."""
    folder = resources.files(PRESET_PACKAGE)
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _one_line(text: str) -> str:
    """Control characters (a newline in a file name or a value) escaped, so a message stays one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _error(text: str) -> ConfigError:
    return ConfigError(_one_line(text))


def _read_file(path: Path) -> tuple[str, str]:
    """The text of a platform file, or a ConfigError saying why it cannot be one."""
    shown = repr(str(path))
    try:
        problem = ("is a directory, not a platform file" if path.is_dir() else "no such file" if not path.exists()
                   else "not a regular file" if not path.is_file() else None)
        if problem is None:
            with path.open("rb") as stream:
                data = stream.read(MAX_FILE_BYTES + 1)
    except (OSError, ValueError) as error:  # (ValueError: a NUL byte in the path)
        raise _error(f"config = {shown}: cannot be read ({getattr(error, 'strerror', None) or error})") from None
    if problem is not None:
        raise _error(f"config = {shown}: {problem}")
    source = str(path)
    if len(data) > MAX_FILE_BYTES:
        raise _error(f"{source}: larger than {MAX_FILE_BYTES} bytes, too large for a platform file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise _error(f"{source}: not UTF-8 text (byte 0x{data[error.start]:02x} at offset {error.start}); "
                     "save it as UTF-8") from None
    return text.removeprefix("\ufeff"), source


def _parse(text: str, source: str) -> dict[str, Any]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise _error(f"{source}: not valid TOML ({error})") from None
    except RecursionError:
        raise _error(f"{source}: arrays or inline tables nested too deeply to parse; a platform needs 4 "
                     "levels") from None
    except ValueError as error:  # e.g. an integer of more digits than Python converts
        raise _error(f"{source}: not valid TOML ({str(error).split(';')[0]})") from None
    check_shape(data, source)
    return data


def read_toml_file(path: str | Path) -> dict[str, Any]:
    """A small TOML file's data, with every way it can fail as a one-line :class:`ConfigError`.

    The guards of platform files (a regular file of at most :data:`MAX_FILE_BYTES`, UTF-8, TOML,
    nesting and array lengths) for other hand-written TOML files, such as camera files.
    """
    text, source = _read_file(Path(path))
    return _parse(text, source)


def _read_toml(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        text, source = _read_file(path)
    else:
        name = str(name_or_path)
        if name not in preset_names():
            raise _error(f"preset = {name!r}: unknown (allowed: {', '.join(preset_names())}, or a .toml file)")
        text = resources.files(PRESET_PACKAGE).joinpath(f"{name}.toml").read_text(encoding="utf-8")
        source = name
    return _parse(text, source), source


def check_shape(data: Any, source: str = "config") -> None:
    """Refuse data nested deeper than :data:`MAX_DEPTH` or with arrays longer than :data:`MAX_ARRAY_ITEMS`.

    Walks the data without recursion, so even a pathological input cannot exhaust the stack here.
    """
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if isinstance(value, (dict, list, tuple)):
            if depth >= MAX_DEPTH:
                raise _error(f"{source}: {where or 'the file'} nests tables and arrays more than {MAX_DEPTH} "
                             "levels deep; a platform needs 4")
            if isinstance(value, dict):
                stack.extend((item, f"{where}.{key}" if where else str(key), depth + 1) for key, item in value.items())
            else:
                if len(value) > MAX_ARRAY_ITEMS:
                    raise _error(f"{source}: {where or 'the file'} is an array of {len(value)} items; a platform's "
                                 f"arrays have at most {MAX_ARRAY_ITEMS}")
                stack.extend((item, f"{where}[{i}]", depth + 1) for i, item in enumerate(value))


_PHRASES = {
    "float_type": "must be a number",
    "int_type": "must be an integer",
    "string_type": "must be a string",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
    "tuple_type": "must be an array",
    "list_type": "must be an array",
}


def describe_validation_error(error: ValidationError, model: type[BaseModel]) -> str:
    """The first problem of a validation error as 'field = value: what is allowed'."""
    first = error.errors(include_url=False)[0]
    location = ".".join(f"[{part}]" if isinstance(part, int) else str(part) for part in first["loc"])
    location = location.replace(".[", "[") or "platform"
    message = first["msg"].removeprefix("Value error, ").replace("Input should be", "must be")
    message = _PHRASES.get(first["type"], message)
    value = _short.repr(first.get("input"))
    if first["type"] == "extra_forbidden":
        allowed = _allowed_keys(model, first["loc"][:-1])
        return f"{location} = {value}: unknown key (allowed: {', '.join(allowed)})"
    if first["type"] == "value_error" and " = " in message:
        return message if not first["loc"] else f"{location}.{message}"
    if first["type"] == "missing":
        return f"{location}: required"
    return f"{location} = {value}: {message}"


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str]:
    current: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        field = current.model_fields.get(part)
        if field is None:
            break
        annotation = field.annotation
        args = getattr(annotation, "__args__", ())
        candidates = [annotation, *args]
        current = next((c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)), current)
    return list(current.model_fields)


def from_dict(data: dict[str, Any], source: str = "config") -> Platform:
    """Validate a plain dictionary (as read from TOML) into a :class:`Platform`."""
    check_shape(data, source)
    try:
        return Platform.model_validate(data)
    except ValidationError as error:
        raise _error(f"{source}: {describe_validation_error(error, Platform)}") from None


def load(name_or_path: str | Path = "filip2015") -> Platform:
    """Load a preset by name (``filip2015``, ``filip2015-small-ball``, ``flat``) or a TOML file.

    Raises :class:`magman.errors.ConfigError` with a one-line message on any invalid value or
    unreadable file.
    """
    data, source = _read_toml(name_or_path)
    return from_dict(data, source)


def to_toml(platform: Platform) -> str:
    """The platform as TOML text that :func:`load` reads back to an equal platform."""
    return tomli_w.dumps(platform.model_dump(mode="json", exclude_none=True))


def replace(platform: Platform, **sections: dict[str, Any]) -> Platform:
    """A copy with some fields of some sections changed, validated again.

    ``replace(p, camera={"rate": 35.0}, rates={"control": 210.0})``.
    """
    data = platform.model_dump(mode="python")
    for section, changes in sections.items():
        if section not in data:
            raise _error(f"{section}: unknown section (allowed: {', '.join(data)})")
        if isinstance(data[section], dict) and isinstance(changes, dict):
            data[section] = {**data[section], **changes}
        else:
            data[section] = changes
    return from_dict(data, platform.name)
