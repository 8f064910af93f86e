"""Settings files: a TOML file's tables mapped onto the parameter dataclasses (the batch and the job list).

Algorithms never read settings; only this loader does, and it refuses a name the dataclass does not have,
naming the file and the setting.
"""

import dataclasses
import tomllib
import typing
from pathlib import Path

from ..errors import InputFileError, ParameterError


def read_settings(path):
    """The dict of a TOML settings file."""
    try:
        return tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise InputFileError(path, f"cannot read the settings ({exc.strerror or exc}).") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(path, f"not valid TOML ({exc}).") from None


def apply_settings(obj, settings, source, where=""):
    """A copy of dataclass ``obj`` with ``settings`` (nested tables for nested dataclasses); ``source`` names
    the file in messages."""
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in settings.items():
        if key not in fields:
            raise ParameterError(f"{source}: unknown setting `{where}{key}` (known: {', '.join(sorted(fields))}).")
        current = getattr(obj, key)
        optional = type(None) in typing.get_args(fields[key].type)
        if value is False and optional and (current is None or dataclasses.is_dataclass(current)):
            changes[key] = None  # `step = false`: an optional step turned off (TOML has no null)
            continue
        if current is None and isinstance(value, dict):  # an optional step off by default (`X | None`): its defaults
            kinds = [t for t in typing.get_args(fields[key].type) if dataclasses.is_dataclass(t)]
            current = kinds[0]() if kinds else None
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            value = apply_settings(current, value, source, f"{where}{key}.")
        elif isinstance(current, tuple) and isinstance(value, list):
            value = tuple(value)
        changes[key] = value
    try:
        return dataclasses.replace(obj, **changes)
    except TypeError as exc:
        raise ParameterError(f"{source}: bad setting in `{where or 'top level'}` ({exc}).") from None
