"""Configuration files: a YAML mapping read with clear errors, and dataclasses built from a
mapping with unknown keys rejected, naming the file, the key and the allowed ones."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

MAX_NODES = 100_000
"""Nodes a configuration file may expand to, its aliases followed: a few hundred bytes of nested
anchors (a "billion laughs") otherwise expand to gigabytes wherever the values are walked."""
MAX_BYTES = 10 * 2**20
"""Bytes of a configuration file."""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing documents that expand past `MAX_NODES` nodes."""

    def get_single_node(self):
        node = super().get_single_node()
        if node is not None:
            _count_expanded(node)
        return node


def _count_expanded(root: yaml.Node) -> int:
    """Nodes of the document with every alias expanded (shared nodes counted at each use);
    each distinct node is visited once, so a bomb is measured without being expanded."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()  # on the current path: meeting one again is a cycle
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        if id(node) in sizes:
            continue
        if isinstance(node, yaml.ScalarNode):
            sizes[id(node)] = 1
            continue
        kids = [k for pair in node.value for k in pair] if isinstance(node, yaml.MappingNode) \
            else list(node.value)
        if not children_done:
            if id(node) in open_nodes:
                raise yaml.YAMLError("a recursive alias (a node that contains itself)")
            open_nodes.add(id(node))
            stack.append((node, True))
            for k in kids:
                if id(k) in open_nodes:
                    raise yaml.YAMLError("a recursive alias (a node that contains itself)")
                if id(k) not in sizes:
                    stack.append((k, False))
            continue
        open_nodes.discard(id(node))
        total = 1 + sum(sizes.get(id(k), 1) for k in kids)
        if total > MAX_NODES:
            raise yaml.YAMLError(f"the document expands to more than {MAX_NODES} nodes (nested "
                                 f"aliases?)")
        sizes[id(node)] = total
    return sizes[id(root)]


def read_mapping(path: str | Path, what: str) -> dict:
    """The YAML file at `path` as a dict (an empty file is an empty mapping). Files over
    `MAX_BYTES`, or expanding past `MAX_NODES` nodes through aliases, are refused."""
    path = Path(path)
    try:
        with open(path, "rb") as f:  # at most MAX_BYTES + 1: a FIFO or a device ends too
            raw = f.read(MAX_BYTES + 1)
        if len(raw) > MAX_BYTES:
            raise ValueError(f"{path}: more than {MAX_BYTES} bytes, more than a {what} file "
                             f"may have")
        data = yaml.load(raw.decode(), Loader=_BoundedLoader)  # noqa: S506 - safe loader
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
