"""YAML and JSON text -> Python objects, in bounded time and memory.

Before any Python object is built, the YAML event stream (libyaml's C parser where available)
is walked once: nesting depth (``limits`` NESTING), nodes with every alias expanded
(YAML_NODES: a billion-laughs alias bomb stops here) and the digits of integers
(INTEGER_DIGITS: Python refuses to parse very long integers, and long ones overflow floats) are
bounded, and an error names the key path. JSON lines get the same bounds on the parsed value.
Syntax errors keep their line and column.
"""

from __future__ import annotations

import re
from typing import Any

from posecli import limits
from posecli.errors import PosecliError

__all__ = ["cut", "load_json", "load_yaml", "load_yaml_all", "measure", "printable", "shown"]

_INT_TAG = "tag:yaml.org,2002:int"
_DIGITS = re.compile(r"[0-9a-fA-F]")


def shown(value: Any, width: int = 60) -> str:
    """``repr(value)`` cut to about ``width`` characters (a quoted value in a message)."""
    text = repr(value) if not isinstance(value, str) or len(value) <= 4 * width else \
        repr(value[: 2 * width])
    return text if len(text) <= width else text[: width - 3] + "..."


def cut(text: str, width: int = 60) -> str:
    """``text`` cut to ``width`` characters, with an ellipsis when cut."""
    return text if len(text) <= width else text[: width - 3] + "..."


def printable(text: str) -> str:
    """``text`` with every character that is not printable escaped (newlines as ``\\n``,
    ESC as ``\\x1b``, bidirectional overrides, undecodable bytes): one line, no terminal
    control, whatever a name holds."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else _escape(c) for c in text)


def _escape(char: str) -> str:
    named = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
    if char in named:
        return named[char]
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else \
        f"\\U{code:08x}"


def _loader():
    import yaml

    return getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Walk:
    """Bounds over one YAML stream's events; ``path`` is the key path for messages."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.depth_limit = limits.limit("NESTING")
        self.node_limit = limits.limit("YAML_NODES")
        self.digit_limit = limits.limit("INTEGER_DIGITS")
        self.anchors: dict[str, tuple[int, int]] = {}  # anchor -> (nodes, height)
        # frames: [anchor, nodes, height, is_mapping, expecting_key, key for messages]
        self.stack: list[list] = []
        self.total = 0  # nodes of the current document, aliases expanded
        self.deepest = 0  # its nesting depth so far (a scalar alone is 0)

    def path(self) -> str:
        parts = []
        for frame in self.stack:
            key = frame[5]
            if key is None:
                continue
            parts.append(f"[{key}]" if isinstance(key, int) else
                         ("." if parts else "") + shown(key, 40).strip("'\""))
        return cut("".join(parts), 120)

    def fail(self, message: str) -> PosecliError:
        at = self.path()
        return PosecliError(f"{self.source}: {at + ': ' if at else ''}{message}")

    def _leaf(self, nodes: int, height: int, scalar: str | None = None) -> None:
        if not self.stack:
            self._count(nodes)
            return
        frame = self.stack[-1]
        if frame[3]:
            if frame[4]:
                frame[5] = scalar if scalar is not None else "?"
            frame[4] = not frame[4]
        elif frame[5] is None:
            frame[5] = 0
        else:
            frame[5] += 1
        frame[1] += nodes
        frame[2] = max(frame[2], height + 1)
        self.deepest = max(self.deepest, len(self.stack) + height)
        if len(self.stack) + height > self.depth_limit:
            raise self.fail(f"nesting deeper than the limit of {self.depth_limit} (set "
                            "POSECLI_MAX_NESTING to raise it)")
        self._count(nodes)

    def _count(self, nodes: int) -> None:
        self.total += nodes
        if self.total > self.node_limit:
            raise self.fail(f"more than {self.node_limit:,} nodes (aliases expanded) exceed the "
                            "limit of nodes of one YAML or JSON document (set "
                            "POSECLI_MAX_YAML_NODES to raise it)")

    def _check_scalar(self, event, resolver) -> None:
        value = event.value
        if len(value) <= self.digit_limit:
            return
        tag = event.tag
        if tag in (None, "!") and event.implicit[0] and value[:1] in "+-0123456789":
            import yaml

            tag = resolver.resolve(yaml.ScalarNode, value, (True, False))
        if tag == _INT_TAG and len(_DIGITS.findall(value)) > self.digit_limit:
            # the key of this value is named by the open frame
            frame = self.stack[-1] if self.stack else None
            if frame is not None and not frame[3]:
                frame[5] = 0 if frame[5] is None else frame[5] + 1
            raise self.fail(f"expected a number, found an integer of "
                            f"{len(_DIGITS.findall(value)):,} digits (the limit is "
                            f"{self.digit_limit})")

    def run(self, text: str) -> None:
        import yaml

        resolver = yaml.resolver.Resolver()
        for event in yaml.parse(text, Loader=_loader()):
            kind = type(event)
            if kind is yaml.ScalarEvent:
                if not (self.stack and self.stack[-1][3] and self.stack[-1][4]):
                    self._check_scalar(event, resolver)
                self._leaf(1, 0, event.value)
                if event.anchor:
                    self.anchors[event.anchor] = (1, 0)
            elif kind is yaml.AliasEvent:
                nodes, height = self.anchors.get(event.anchor, (1, 0))
                self._leaf(nodes, height, "*" + event.anchor)
            elif kind in (yaml.SequenceStartEvent, yaml.MappingStartEvent):
                self.deepest = max(self.deepest, len(self.stack) + 1)
                if len(self.stack) + 1 > self.depth_limit:
                    raise self.fail(f"nesting deeper than the limit of {self.depth_limit} (set "
                                    "POSECLI_MAX_NESTING to raise it)")
                self._advance_key()
                self.stack.append([event.anchor, 1, 1, kind is yaml.MappingStartEvent, True,
                                   None])
                self._count(1)
            elif kind in (yaml.SequenceEndEvent, yaml.MappingEndEvent):
                anchor, nodes, height, *_ = self.stack.pop()
                if anchor:
                    self.anchors[anchor] = (nodes, height)
                if self.stack:
                    frame = self.stack[-1]
                    frame[1] += nodes
                    frame[2] = max(frame[2], height + 1)
            elif kind is yaml.DocumentStartEvent:
                self.total, self.deepest, self.anchors = 0, 0, {}

    def _advance_key(self) -> None:
        """A collection starts as a value (or key) of the open frame: move its key on."""
        if not self.stack:
            return
        frame = self.stack[-1]
        if frame[3]:
            if frame[4]:
                frame[5] = "?"
            frame[4] = not frame[4]
        else:
            frame[5] = 0 if frame[5] is None else frame[5] + 1


def measure(text: str, source: str = "<text>") -> tuple[int, int]:
    """(nodes with aliases expanded, nesting depth) of a one-document YAML text, within the
    bounds (an error beyond them)."""
    walk = _Walk(source)
    try:
        walk.run(text)
    except Exception as exc:
        import yaml

        if isinstance(exc, yaml.YAMLError):
            raise _yaml_error(exc, source) from None
        raise
    return walk.total, walk.deepest


def _yaml_error(exc: Exception, source: str) -> PosecliError:
    import yaml

    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        problem = exc.problem or exc.context or "invalid YAML"
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        return PosecliError(f"{source}: {at}YAML syntax error: {cut(problem, 200)}")
    return PosecliError(f"{source}: YAML error: {cut(str(exc), 200)}")


def _load(text: str, source: str, *, stream: bool) -> Any:
    import yaml

    try:
        _Walk(source).run(text)
        if stream:
            return list(yaml.load_all(text, Loader=_loader()))
        return yaml.load(text, Loader=_loader())
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, source) from None
    except PosecliError:
        raise
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        # a tagged scalar the safe constructor cannot build (!!timestamp 2001-13-45)
        raise PosecliError(f"{source}: YAML error: cannot read a value "
                           f"({cut(str(exc), 200)})") from None


def load_yaml(text: str, source: str) -> Any:
    """One YAML (or JSON) document -> Python objects, bounded as the module says."""
    return _load(text, source, stream=False)


def load_yaml_all(text: str, source: str) -> list:
    """Every document of a YAML stream (``---`` separated), each bounded on its own."""
    return _load(text, source, stream=True)


def load_json(line: str, source: str) -> Any:
    """One JSON value (a JSON line) -> Python objects, with the YAML bounds."""
    import json

    digits = limits.limit("INTEGER_DIGITS")

    def parse_int(text: str) -> int:
        if len(text.lstrip("-")) > digits:
            raise PosecliError(f"{source}: expected a number, found an integer of "
                               f"{len(text.lstrip('-')):,} digits (the limit is {digits})")
        return int(text)

    try:
        value = json.loads(line, parse_int=parse_int)
    except json.JSONDecodeError as exc:
        raise PosecliError(f"{source}, column {exc.colno}: JSON syntax error: "
                           f"{exc.msg}") from None
    except RecursionError:
        value = None
        _too_deep(source)
    _check_tree(value, source)
    return value


def _too_deep(source: str) -> None:
    bound = limits.limit("NESTING")
    raise PosecliError(f"{source}: nesting deeper than the limit of {bound} (set "
                       "POSECLI_MAX_NESTING to raise it)")


def _check_tree(value: Any, source: str) -> None:
    """Depth and node count of a parsed JSON value, without recursion."""
    depth_limit, node_limit = limits.limit("NESTING"), limits.limit("YAML_NODES")
    todo, nodes = [(value, 0)], 0
    while todo:
        item, depth = todo.pop()
        nodes += 1
        if nodes > node_limit:
            raise PosecliError(f"{source}: more than {node_limit:,} values exceed the limit of "
                               "nodes of one YAML or JSON document (set POSECLI_MAX_YAML_NODES "
                               "to raise it)")
        if isinstance(item, (list, dict)):
            if depth + 1 > depth_limit:
                _too_deep(source)
            children = item.values() if isinstance(item, dict) else item
            todo.extend((c, depth + 1) for c in children)
