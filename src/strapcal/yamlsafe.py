"""Bounded, safe YAML loading for every file a user writes.

Anchors and aliases are allowed, but a document whose aliases would expand it by more than
:data:`MAX_ALIAS_NODES` nodes (a "billion laughs" bomb: nine levels of nine aliases add 387
million) or that contains itself is refused before anything is built, in time linear in the
nodes written out. :func:`safe_load` is ``yaml.safe_load`` with that check (session.yaml,
protocols, sensor models); :mod:`strapcal.pipeline.yamlio` runs :func:`check_aliases` on
pipeline.yaml. Imports nothing heavier than PyYAML.
"""

from __future__ import annotations

import os
from typing import Any

import yaml

from strapcal.errors import ConfigError

__all__ = ["load_document", "MAX_ALIAS_NODES", "check_aliases", "safe_load"]

#: Most nodes aliases may add to a document once expanded (beyond the nodes written out). Real
#: files reuse a few small anchors; nine levels of nine aliases would add 387 million.
MAX_ALIAS_NODES = 100_000


def _mark(node: yaml.Node) -> tuple[int, int]:
    return (node.start_mark.line + 1, node.start_mark.column + 1)


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def check_aliases(root: yaml.Node, *, source: str, limit: int = MAX_ALIAS_NODES) -> None:
    """Refuse a composed document that aliases expand too far, or that contains itself.

    Counts, in time linear in the nodes written out, how many nodes the document has once every
    alias is replaced by a copy of its anchor.

    Raises
    ------
    ConfigError
        ``source:LINE:COL: ...`` at the anchor that expands the most (or that refers to itself).

    Examples
    --------
    >>> check_aliases(yaml.compose("a: &x [1, 2]\\nb: *x\\n"), source="f.yaml")
    >>> bomb = "a: &a [x, x, x]\\nb: &b [*a, *a, *a]\\nc: [*b, *b, *b]\\n"
    >>> try:
    ...     check_aliases(yaml.compose(bomb), source="f.yaml", limit=20)
    ... except ConfigError as exc:
    ...     print(str(exc).split(";")[0])
    f.yaml:2:4: aliases expand this file to 61 nodes, 51 more than written (limit 20)
    """
    sizes: dict[int, int] = {}
    seen: dict[int, yaml.Node] = {}
    refs: dict[int, int] = {}
    open_: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            open_.discard(key)
            sizes[key] = 1 + sum(sizes[id(c)] for c in _children(node))
            continue
        refs[key] = refs.get(key, 0) + 1
        if key in open_:
            line, col = _mark(node)
            raise ConfigError(
                f"{source}:{line}:{col}: this anchor is used inside itself (a recursive "
                "alias); a file holds plain, finite data"
            )
        if key in seen:
            continue
        seen[key] = node
        open_.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in reversed(_children(node)))
    total = sizes[id(root)]
    extra = total - len(seen)
    if extra <= limit:
        return
    worst = max((k for k in seen if refs[k] > 1), key=lambda k: sizes[k] * (refs[k] - 1))
    line, col = _mark(seen[worst])
    raise ConfigError(
        f"{source}:{line}:{col}: aliases expand this file to {total} nodes, {extra} more than "
        f"written (limit {limit}); write the repeated values out or use fewer aliases"
    )


#: libyaml's parser where PyYAML has it (faster), else PyYAML's own.
_FAST_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def safe_load(text: str, *, source: str, loader: Any = yaml.SafeLoader) -> Any:
    """``yaml.safe_load`` refusing alias bombs and recursive aliases (:func:`check_aliases`).

    ``loader`` is a safe loader class (``yaml.SafeLoader`` or ``yaml.CSafeLoader``). YAML syntax
    errors propagate as :class:`yaml.YAMLError`, for the caller to word; the alias checks raise
    :class:`~strapcal.errors.ConfigError`.

    >>> safe_load("a: &x {k: 1}\\nb: *x\\n", source="s.yaml")
    {'a': {'k': 1}, 'b': {'k': 1}}
    """
    if loader not in (yaml.SafeLoader, _FAST_LOADER):
        raise TypeError(f"safe_load needs a safe loader class, got {loader!r}")
    ldr = loader(text)
    try:
        node = ldr.get_single_node()
        if node is None:
            return None
        check_aliases(node, source=source)
        return ldr.construct_document(node)
    finally:
        ldr.dispose()


def load_document(text: str | bytes, *, source: str) -> Any:
    """A user's YAML document (UTF-8 bytes or text) with aliases bounded (:func:`safe_load`);
    undecodable text and YAML syntax errors become one-line
    :class:`~strapcal.errors.ConfigError` naming ``source`` (and the line)."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(
                f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start})"
            ) from None
    try:
        return safe_load(text, source=str(source))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{source}: invalid YAML{where}: {problem}") from None


def read_user_file(path: str | os.PathLike[str], *, what: str) -> bytes:
    """The bytes of a file the user named (``what``: e.g. ``"noise-model file"``), or a
    :class:`~strapcal.errors.ConfigError` naming the path: missing, a folder, unreadable."""
    from pathlib import Path

    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a folder, not a {what}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the {what} ({exc.strerror})") from None
