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
anchors (a "billion laughs") otherwise expand to gigabytes wherever the values are walked. Also
the nodes it may hold as written, counted while it is parsed: a 10 MB flow list is refused after
its first 100 000 entries, not parsed whole first."""
MAX_DEPTH = 64
"""How deep a configuration file may nest (the shipped ones nest 4 deep), its aliases followed;
counted while it is parsed, before the parser's recursion could overflow Python's stack."""
MAX_BYTES = 10 * 2**20
"""Bytes of a configuration file."""


class YAMLLimitError(yaml.YAMLError):
    """A document past `MAX_NODES` or `MAX_DEPTH`: said as such, not as invalid YAML."""


class _Limits(yaml.composer.Composer):
    """PyYAML's composer, counting nodes and depth as it makes them: it stops at the first
    node past `MAX_NODES` or `MAX_DEPTH`, before the rest of the document is parsed."""

    def compose_document(self):
        self._nodes, self._depth = 0, 0
        return super().compose_document()

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):  # a node made already
            return super().compose_node(parent, index)
        self._nodes += 1
        self._depth += 1
        mark = self.peek_event().start_mark
        if self._depth > MAX_DEPTH:
            raise YAMLLimitError(f"nested more than {MAX_DEPTH} levels deep{_at(mark)}")
        if self._nodes > MAX_NODES:
            raise YAMLLimitError(f"more than {MAX_NODES} nodes{_at(mark)}")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def get_single_node(self):
        node = super().get_single_node()
        if node is not None:
            _count_expanded(node)
        return node


class _PyBoundedLoader(_Limits, yaml.SafeLoader):
    """PyYAML's safe loader (all Python) with this module's composer."""


if getattr(yaml, "__with_libyaml__", False):
    from yaml.cyaml import CParser

    class _CBoundedLoader(_Limits, CParser, yaml.constructor.SafeConstructor,
                          yaml.resolver.Resolver):
        """libyaml's parser (C: a 10 MB file's events in a second, where PyYAML's takes
        minutes), this module's composer, PyYAML's safe constructor."""

        def __init__(self, stream) -> None:
            CParser.__init__(self, stream)
            _Limits.__init__(self)
            yaml.constructor.SafeConstructor.__init__(self)
            yaml.resolver.Resolver.__init__(self)

    _BoundedLoader: type = _CBoundedLoader
else:  # pragma: no cover - PyYAML built without libyaml
    _BoundedLoader = _PyBoundedLoader


def _count_expanded(root: yaml.Node) -> tuple[int, int]:
    """Nodes and depth of the document with every alias expanded (shared nodes counted at
    each use); each distinct node is visited once, so a bomb is measured without being
    expanded."""
    sizes: dict[int, tuple[int, int]] = {}
    open_nodes: set[int] = set()  # on the current path: meeting one again is a cycle
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        if id(node) in sizes:
            continue
        if isinstance(node, yaml.ScalarNode):
            sizes[id(node)] = (1, 1)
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
        total = 1 + sum(sizes.get(id(k), (1, 1))[0] for k in kids)
        depth = 1 + max((sizes.get(id(k), (1, 1))[1] for k in kids), default=0)
        if total > MAX_NODES:
            raise YAMLLimitError(f"the document expands to more than {MAX_NODES} nodes "
                                 f"(nested aliases?)")
        if depth > MAX_DEPTH:
            raise YAMLLimitError(f"the document nests more than {MAX_DEPTH} levels deep, its "
                                 f"aliases followed")
        sizes[id(node)] = (total, depth)
    return sizes[id(root)]


def _at(mark) -> str:
    return "" if mark is None else f" (at line {mark.line + 1}, column {mark.column + 1})"


def read_mapping(path: str | Path, what: str) -> dict:
    """The YAML file at `path` as a dict (an empty file is an empty mapping). Files over
    `MAX_BYTES`, holding or expanding (through aliases) to more than `MAX_NODES` nodes, or
    nesting more than `MAX_DEPTH` deep, are refused (ValueError naming the file and the
    limit), the node count and depth while the file is parsed."""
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
    except YAMLLimitError as exc:
        raise ValueError(f"{path}: {exc}, more than a {what} file may (at most {MAX_NODES} "
                         f"nodes, {MAX_DEPTH} levels)") from None
    except yaml.YAMLError as exc:
        if "maximum nesting depth" in (getattr(exc, "problem", None) or ""):  # libyaml's own
            raise ValueError(f"{path}: nested more than {MAX_DEPTH} levels deep"
                             f"{_at(getattr(exc, 'problem_mark', None))}, more than a {what} "
                             f"file may (at most {MAX_NODES} nodes, {MAX_DEPTH} levels)") \
                from None
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    except RecursionError:  # a guard: the composer's own limit comes first
        raise ValueError(f"{path}: nested too deep for the {what} file's parser (at most "
                         f"{MAX_DEPTH} levels)") from None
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
