"""Loading platforms from TOML presets or files, with one-line error messages."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from magman.errors import ConfigError

from .models import Platform

PRESET_PACKAGE = "magman.config.presets"


def preset_names() -> list[str]:
    """Names of the bundled presets."""
    folder = resources.files(PRESET_PACKAGE)
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read_toml(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"config = {str(name_or_path)!r}: no such file")
        text, source = path.read_text(), str(path)
    else:
        name = str(name_or_path)
        if name not in preset_names():
            raise ConfigError(f"preset = {name!r}: unknown (allowed: {', '.join(preset_names())}, or a .toml file)")
        text = resources.files(PRESET_PACKAGE).joinpath(f"{name}.toml").read_text()
        source = name
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{source}: not valid TOML ({error})") from None


def describe_validation_error(error: ValidationError, model: type[BaseModel]) -> str:
    """The first problem of a validation error as 'field = value: what is allowed'."""
    first = error.errors(include_url=False)[0]
    location = ".".join(f"[{part}]" if isinstance(part, int) else str(part) for part in first["loc"])
    location = location.replace(".[", "[")
    message = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        allowed = _allowed_keys(model, first["loc"][:-1])
        return f"{location} = {first['input']!r}: unknown key (allowed: {', '.join(allowed)})"
    if first["type"] == "value_error" and " = " in message:
        return f"{location}.{message}" if location else message
    if first["type"] == "missing":
        return f"{location}: required"
    return f"{location} = {first['input']!r}: {message}"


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
    try:
        return Platform.model_validate(data)
    except ValidationError as error:
        raise ConfigError(f"{source}: {describe_validation_error(error, Platform)}") from None


def load(name_or_path: str | Path = "filip2015") -> Platform:
    """Load a preset by name (``filip2015``, ``filip2015-small-ball``, ``flat``) or a TOML file.

    Raises :class:`magman.errors.ConfigError` with a one-line message on any invalid value.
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
            raise ConfigError(f"{section}: unknown section (allowed: {', '.join(data)})")
        if isinstance(data[section], dict):
            data[section] = {**data[section], **changes}
        else:
            data[section] = changes
    return from_dict(data, platform.name)
