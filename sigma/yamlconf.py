"""Configuration files: a YAML mapping read with clear errors, and dataclasses built from a
mapping with unknown keys rejected, naming the file, the key and the allowed ones."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def read_mapping(path: str | Path, what: str) -> dict:
    """The YAML file at `path` as a dict (an empty file is an empty mapping)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, expected a {what} file") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the {what} file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file, expected {what} YAML") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of {what} keys, got {type(data).__name__}")
    return data


def build_strict(cls: type[T], data: dict, where: str,
                 convert: Callable[[str, Any], Any] | None = None) -> T:
    """`cls(**data)` for a dataclass, refusing keys it does not have; `convert(key, value)`
    adapts YAML values (lists to tuples, say). Errors name `where`."""
    known = [f.name for f in fields(cls)]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; allowed: {', '.join(known)}")
    values = {}
    for key, value in data.items():
        try:
            values[key] = convert(key, value) if convert else value
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {key} = {value!r}: {exc}") from None
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
