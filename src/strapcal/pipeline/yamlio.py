"""A safe YAML loader that remembers where every value came from.

Only plain data is accepted (null, booleans, numbers, strings, lists and mappings): any tag that
would construct an object (``!!python/object``, ``!!binary``, ``!!set``, custom ``!tags``) is refused
with a located :class:`~strapcal.errors.ConfigError`. Unquoted dates stay strings, so values always
serialise to canonical JSON for the cache keys.

Mappings load as :class:`YMap` and lists as :class:`YList`; both are ordinary ``dict``/``list``
subclasses carrying the 1-based ``(line, column)`` of the node itself, of each key and of each value.

Aliases that would expand the document too far, or that refer to themselves, are refused before
anything is built (:func:`strapcal.yamlsafe.check_aliases`).
"""

from __future__ import annotations

from typing import Any

import yaml

from strapcal.errors import ConfigError
from strapcal.yamlsafe import check_aliases

__all__ = ["Mark", "YList", "YMap", "load_yaml", "mark_of"]

Mark = tuple[int, int]

_PLAIN_TAGS = {
    "tag:yaml.org,2002:null",
    "tag:yaml.org,2002:bool",
    "tag:yaml.org,2002:int",
    "tag:yaml.org,2002:float",
    "tag:yaml.org,2002:str",
    "tag:yaml.org,2002:seq",
    "tag:yaml.org,2002:map",
    "tag:yaml.org,2002:timestamp",
}


class YMap(dict):  # type: ignore[type-arg]
    """A mapping with the position of the node, of each key and of each value."""

    mark: Mark = (1, 1)

    def __init__(self) -> None:
        super().__init__()
        self.key_marks: dict[Any, Mark] = {}
        self.value_marks: dict[Any, Mark] = {}


class YList(list):  # type: ignore[type-arg]
    """A list with the position of the node and of each item."""

    mark: Mark = (1, 1)

    def __init__(self) -> None:
        super().__init__()
        self.item_marks: list[Mark] = []


def _mark(node: yaml.Node) -> Mark:
    return (node.start_mark.line + 1, node.start_mark.column + 1)


def mark_of(container: Any, key: Any, *, value: bool = True) -> Mark:
    """Position of ``container[key]`` (its value, or its key with ``value=False``)."""
    if isinstance(container, YMap):
        marks = container.value_marks if value else container.key_marks
        return marks.get(key, container.mark)
    if isinstance(container, YList) and isinstance(key, int) and 0 <= key < len(container):
        return container.item_marks[key]
    return getattr(container, "mark", (1, 1))


class _Loader(yaml.SafeLoader):
    def __init__(self, stream: str, filename: str) -> None:
        super().__init__(stream)
        self.filename = filename

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        if node.tag not in _PLAIN_TAGS:
            line, col = _mark(node)
            tag = node.tag.replace("tag:yaml.org,2002:", "!!")
            raise ConfigError(
                f"{self.filename}:{line}:{col}: tag {tag!r} is not allowed: "
                f"{self.filename} holds plain data only (remove the tag)"
            )
        return super().construct_object(node, deep=deep)


def _construct_map(loader: _Loader, node: yaml.MappingNode) -> YMap:
    loader.flatten_mapping(node)
    out = YMap()
    out.mark = _mark(node)
    for knode, vnode in node.value:
        key = loader.construct_object(knode, deep=True)
        line, col = _mark(knode)
        if not isinstance(key, str | int | float | bool) and key is not None:
            raise ConfigError(f"{loader.filename}:{line}:{col}: mapping keys must be plain scalars")
        if key in out:
            raise ConfigError(f"{loader.filename}:{line}:{col}: duplicate key {key!r}")
        out[key] = loader.construct_object(vnode, deep=True)
        out.key_marks[key] = (line, col)
        out.value_marks[key] = _mark(vnode)
    return out


def _construct_seq(loader: _Loader, node: yaml.SequenceNode) -> YList:
    out = YList()
    out.mark = _mark(node)
    for item in node.value:
        out.append(loader.construct_object(item, deep=True))
        out.item_marks.append(_mark(item))
    return out


def _construct_timestamp(loader: _Loader, node: yaml.ScalarNode) -> str:
    return str(loader.construct_scalar(node))


_Loader.add_constructor("tag:yaml.org,2002:map", _construct_map)  # type: ignore[arg-type]
_Loader.add_constructor("tag:yaml.org,2002:seq", _construct_seq)  # type: ignore[arg-type]
_Loader.add_constructor("tag:yaml.org,2002:timestamp", _construct_timestamp)  # type: ignore[arg-type]


def load_yaml(text: str, *, filename: str) -> Any:
    """Parse ``text`` as plain-data YAML; errors are ``filename:LINE:COL: message``.

    >>> doc = load_yaml("a:\\n  b: 1\\n", filename="x.yaml")
    >>> doc["a"]["b"], doc["a"].value_marks["b"]
    (1, (2, 6))
    """
    loader = _Loader(text, filename)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        check_aliases(node, source=filename)
        return loader.construct_document(node)
    except ConfigError:
        raise
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark is not None else (1, 1)
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        raise ConfigError(f"{filename}:{line}:{col}: invalid YAML: {problem}") from None
    except yaml.YAMLError as exc:
        msg = " ".join(str(exc).split())
        raise ConfigError(f"{filename}:1:1: invalid YAML: {msg}") from None
    finally:
        loader.dispose()
