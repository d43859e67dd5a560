"""A strict, bounded YAML loader for space files (PyYAML's SafeLoader, tightened).

``yaml.safe_load`` is safe against code execution but not against three mistakes
and one attack that a space file can contain:

* **duplicate keys** (``lr:`` written twice): YAML's spec forbids them but PyYAML
  keeps the last one silently, so a search may run with a value the author did not
  mean. Here they are an error naming the key and both lines.
* **alias bombs** ("billion laughs": ``a: &a [x, x]``, ``b: &b [*a, *a]``, ...):
  PyYAML shares aliased nodes, so loading is quick, but everything that walks the
  result afterwards (deep copies, JSON for the fingerprint, ``space.yaml``) expands
  them and hangs the CPU. The composer here counts alias events (``MAX_ALIASES``)
  and the size of the document with every alias expanded (``MAX_EXPANDED_NODES``),
  and stops at the first node over either cap, before anything is expanded.
* **deep nesting** (``[[[[...]]]]``): PyYAML recurses once per level and would hit
  Python's recursion limit with a traceback; capped at ``MAX_DEPTH``.
* **recursive aliases** (``&a [*a]``): a self-containing value, refused.

Every problem is a :class:`YAMLLoadError` (a ``yaml.YAMLError``) with ``problem``
and ``problem_mark`` set, so callers that report ``line N: problem`` for PyYAML's own
errors report these the same way (``Space.from_yaml`` adds the file name, and refuses
a file that is not UTF-8 before parsing).
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, SequenceNode

from ..errors import VprsearchError

__all__ = ["StrictSafeLoader", "YAMLLoadError", "load_yaml", "MAX_ALIASES", "MAX_EXPANDED_NODES", "MAX_DEPTH"]

MAX_ALIASES = 100  # a space file needs a handful at most
MAX_EXPANDED_NODES = 100_000  # the largest shipped space has a few hundred nodes
MAX_DEPTH = 100  # nesting levels (mappings / sequences)
_MERGE_TAG = "tag:yaml.org,2002:merge"


class YAMLLoadError(yaml.YAMLError, VprsearchError):
    """A YAML document this loader refuses: ``problem`` says why, ``problem_mark`` where."""

    def __init__(self, problem: str, mark: yaml.Mark | None = None):
        self.problem, self.problem_mark = problem, mark
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = f"line {self.problem_mark.line + 1}: " if self.problem_mark is not None else ""
        return where + self.problem


class StrictSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys and caps aliases, size and depth."""

    def __init__(self, stream: Any):
        super().__init__(stream)
        self._aliases = 0
        self._depth = 0
        self._expanded: dict[int, int] = {}  # id(node) -> nodes it stands for, aliases expanded

    # ---------------------------------------------------------------- composing
    def compose_node(self, parent: Node | None, index: Any) -> Node | None:
        """Compose as PyYAML does, counting aliases, depth and the expanded size."""
        mark = self.peek_event().start_mark
        is_alias = self.check_event(yaml.AliasEvent)
        if is_alias:
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise YAMLLoadError(
                    f"more than {MAX_ALIASES} aliases (*name); a space file does not need that many (alias bomb?)", mark
                )
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise YAMLLoadError(f"nested more than {MAX_DEPTH} levels deep", mark)
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if is_alias:  # the anchored node: counted when it was composed ...
            size = self._expanded.get(id(node))
            if size is None:  # ... unless it is still being composed: it contains itself
                raise YAMLLoadError("a recursive alias (a value that contains itself) is not allowed", mark)
        else:
            size = 1 + sum(self._expanded[id(child)] for child in self._children(node))
            self._expanded[id(node)] = size
        if size > MAX_EXPANDED_NODES:
            raise YAMLLoadError(
                f"the document expands to more than {MAX_EXPANDED_NODES} values "
                "once its aliases are expanded (alias bomb?)",
                mark,
            )
        return node

    @staticmethod
    def _children(node: Node) -> list[Node]:
        if isinstance(node, SequenceNode):
            return list(node.value)
        if isinstance(node, MappingNode):
            return [n for pair in node.value for n in pair]
        return []

    # ------------------------------------------------------------- constructing
    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict:
        """Refuse a key written twice in one mapping (merge keys ``<<`` may be overridden)."""
        if isinstance(node, MappingNode):
            seen: dict[Any, yaml.Mark] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # unhashable: the base class reports it
                    continue
                if first is not None:
                    raise YAMLLoadError(f"duplicate key {key!r} (first at line {first.line + 1})", key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


def load_yaml(text: str) -> Any:
    """Parse one YAML document with :class:`StrictSafeLoader` (errors: ``yaml.YAMLError``)."""
    loader = StrictSafeLoader(text)
    try:
        return loader.get_single_data()
    except RecursionError:  # a safety net: MAX_DEPTH should stop it first
        raise YAMLLoadError(f"nested too deeply (more than {MAX_DEPTH} levels)") from None
    finally:
        loader.dispose()
