"""YAML input with limits: the one reader of grid files and ``--set`` values.

Hostile YAML is refused before it costs time or memory (docs/grids.md, "Input limits"):

- a file over :data:`MAX_BYTES` is refused from its size, before it is read in full;
- anchors and aliases (``&a``, ``*a``) are refused at the first one, before the document
  is composed, so an alias bomb is never expanded;
- more than :data:`MAX_NODES` values, nesting deeper than :data:`MAX_DEPTH` and integer
  literals longer than :data:`MAX_INT_CHARS` are refused (a grid needs a few hundred
  values; Python would raise RecursionError / ValueError on the others);
- a mapping with the same key twice is refused, naming the key and both lines.

Errors are :class:`YamlInputError`: one line, ``line L, column C: <problem>``, quoting
input only through :func:`harness.contract.short`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer, ComposerError
from yaml.constructor import ConstructorError

from harness.contract import short

MAX_BYTES = 1_000_000
"""Largest grid file read (the shipped grids are under 2 kB)."""
MAX_DEPTH = 32
"""Deepest nesting of lists and mappings (a grid needs 4)."""
MAX_NODES = 20_000
"""Most values (scalars, lists, mappings) in one document (a grid holds a few hundred)."""
MAX_INT_CHARS = 40
"""Longest integer literal (a seed below 2**32 has 10 digits)."""
_MERGE = "tag:yaml.org,2002:merge"


class YamlInputError(ValueError):
    """YAML that is refused; ``str()`` is one line (where, then what)."""


class _Checks(Composer):
    """The composer's and constructor's checks, on the events of either parser."""

    _depth = _nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise ComposerError(None, None, "anchors and aliases (&name, *name) are not "
                                "allowed: write each value out", event.start_mark)
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise ComposerError(None, None, f"more than {MAX_NODES:,} values",
                                event.start_mark)
        if self._depth >= MAX_DEPTH:
            raise ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                event.start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        first: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE:
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                line = first.get(key)
            except TypeError:  # unhashable: the SafeConstructor says so below
                continue
            if line is not None:
                raise ConstructorError(None, None, f"duplicate key {short(key)} (first on "
                                       f"line {line})", key_node.start_mark)
            first[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: Any) -> int:
        text = self.construct_scalar(node)
        if len(text) > MAX_INT_CHARS:
            raise ConstructorError(None, None, f"integer literal of {len(text)} characters "
                                   f"(at most {MAX_INT_CHARS})", node.start_mark)
        return super().construct_yaml_int(node)


if hasattr(yaml, "CSafeLoader"):  # PyYAML built with libyaml
    class _StrictLoader(_Checks, yaml.CSafeLoader):  # type: ignore[misc]
        """libyaml's safe loader (C: the events come fast) under PyYAML's own composer
        (Python, before libyaml's in the MRO, so each event is checked before anything
        is built)."""

        def __init__(self, stream: str) -> None:
            yaml.CSafeLoader.__init__(self, stream)
            Composer.__init__(self)  # the Python composer's state (CSafeLoader has none)
else:
    class _StrictLoader(_Checks, yaml.SafeLoader):  # type: ignore[no-redef]
        """``yaml.SafeLoader`` with the checks."""


_StrictLoader.add_constructor("tag:yaml.org,2002:int", _Checks.construct_yaml_int)


def loads(text: str) -> Any:
    """Parse one YAML document with the limits above; raise :class:`YamlInputError`."""
    if len(text) > MAX_BYTES:
        raise YamlInputError(f"{len(text):,} characters; at most {MAX_BYTES:,}")
    loader = _StrictLoader(text)
    try:
        return loader.get_single_data()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "YAML"
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        raise YamlInputError(f"{where}: invalid YAML: {problem[:200]}") from None
    except yaml.YAMLError as exc:
        raise YamlInputError(f"invalid YAML: {str(exc)[:200]}") from None
    finally:
        loader.dispose()


def load_file(path: str | Path) -> Any:
    """Read and parse a YAML file of at most :data:`MAX_BYTES` bytes.

    The size is checked from the file system, then at most ``MAX_BYTES + 1`` bytes are
    read (a file that grows, or a pipe, is refused the same way). ``FileNotFoundError``
    and ``OSError`` pass through; the rest is :class:`YamlInputError`.
    """
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise YamlInputError(f"file of {size:,} bytes; a grid file may hold at most "
                             f"{MAX_BYTES:,}")
    with path.open("rb") as fh:
        data = fh.read(MAX_BYTES + 1)
    if len(data) > MAX_BYTES:
        raise YamlInputError(f"more than {MAX_BYTES:,} bytes; a grid file may hold at most "
                             f"{MAX_BYTES:,}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise YamlInputError(f"not UTF-8 text (byte {exc.start})") from None
    return loads(text)
