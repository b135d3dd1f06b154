"""The HIERARCHY block of a BVH file, parsed statement by statement with the line of each.

``ROOT name`` / ``JOINT name`` / ``End Site`` open a block in braces, ``OFFSET x y z`` and
``CHANNELS n name...`` describe the innermost one. Keywords and channel names are
case-insensitive; a joint's name is the rest of its line (so it may hold spaces); a brace may
stand on its own line or end the keyword's. See :mod:`posecli.readers.bvh`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from posecli import limits
from posecli.errors import PosecliError

__all__ = ["CHANNELS", "COUNT", "NUMBER", "BvhFile", "Hierarchy", "fail", "parse_hierarchy"]

CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {c.lower(): c for c in CHANNELS}
# ASCII digits only: str.isdigit and \d also take other scripts' digits ('³', '٣'), which int()
# or numpy then refuse
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z", re.ASCII)
COUNT = re.compile(r"[0-9]+\Z")

Token = tuple[str, int]  # (text, line)


def fail(source: str, line: int | None, message: str) -> PosecliError:
    """The one-line error ``source: line N: message``."""
    return PosecliError(f"{source}: line {line}: {message}" if line else f"{source}: {message}")


@dataclass(frozen=True)
class Hierarchy:
    """names (J,), parents (J,) int (-1 for the root; parents come before children), offsets
    (J, 3), each joint's channel names as listed, End Sites as (joint, (3,) offset), and the
    line of each joint's keyword."""

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, np.ndarray], ...]
    lines: tuple[int, ...]


def _tokens(header: str) -> list[Token]:
    """(token, line) pairs; a ROOT/JOINT name is the rest of its line, ``End Site`` one token."""
    out: list[Token] = []
    for number, line in enumerate(header.split("\n"), start=1):
        parts = line.split()
        if not parts:
            continue
        head = parts[0].upper()
        brace = len(parts) > 1 and parts[-1] == "{"
        if head in ("ROOT", "JOINT"):
            name = " ".join(parts[1:len(parts) - brace])
            out += [(head, number), (name, number)] if name else [(head, number)]
            parts = ["{"] if brace else []
        elif head == "END":
            out.append(("END SITE" if len(parts) > 1 and parts[1].upper() == "SITE" else "END",
                        number))
            parts = ["{"] if brace else []
        out += [(p, number) for p in parts]
    return out


def _shown(token: Token | None) -> str:
    return "nothing" if token is None else repr(token[0][:40])


class _Parser:
    """One pass over the tokens; ``stack`` holds the open blocks as (joint, or -1 for an End
    Site; line of its keyword)."""

    def __init__(self, tokens: list[Token], source: str) -> None:
        self.tokens, self.source, self.i = tokens, source, 1
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float] | None] = []
        self.channels: list[tuple[str, ...] | None] = []
        self.lines: list[int] = []
        self.first: dict[str, int] = {}  # joint name -> line of its keyword
        self.ends: list[tuple[int, np.ndarray]] = []
        self.stack: list[tuple[int, int]] = []
        self.end_offset: list[float] | None = None
        self.closed = False
        self.joint_limit = limits.limit("JOINTS")

    def peek(self, k: int = 0) -> Token | None:
        return self.tokens[self.i + k] if self.i + k < len(self.tokens) else None

    def error(self, line: int, message: str) -> PosecliError:
        return fail(self.source, line, message)

    def run(self) -> None:
        while self.i < len(self.tokens):
            tok, line = self.tokens[self.i]
            key = tok.upper()
            if self.closed:
                raise self.error(line, f"expected MOTION after the root's closing brace, found "
                                 f"{tok[:40]!r}")
            if key in ("ROOT", "JOINT"):
                self.joint(key, line)
            elif key == "END SITE":
                self.end_site(line)
            elif key == "OFFSET":
                self.offset(line)
            elif key == "CHANNELS":
                self.channel_list(line)
            elif tok == "}":
                self.close(line)
            else:
                raise self.error(line, "expected JOINT, End Site, OFFSET, CHANNELS or '}', "
                                 f"found {tok[:40]!r}")

    def joint(self, key: str, line: int) -> None:
        if key == "ROOT" and (self.stack or self.names):
            raise self.error(line, "expected one ROOT, found a second one (posecli reads one "
                             "skeleton per file)")
        if key == "JOINT" and not self.stack:
            raise self.error(line, "expected ROOT before the first JOINT, found JOINT")
        if self.stack and self.stack[-1][0] < 0:
            raise self.error(line, f"expected '}}' closing the End Site of line "
                             f"{self.stack[-1][1]}, found {key}")
        name_tok = self.peek(1)
        if name_tok is None or name_tok[1] != line or name_tok[0] == "{":
            raise self.error(line, f"{key}: expected a joint name, found none")
        name = name_tok[0]
        if name in self.first:
            raise self.error(line, f"expected unique joint names, found {name!r} again (first "
                             f"at line {self.first[name]})")
        if len(self.names) + 1 > self.joint_limit:
            limits.check("JOINTS", len(self.names) + 1, f"{self.source}: line {line}: joints")
        brace = self.peek(2)
        if brace is None or brace[0] != "{":
            raise self.error(brace[1] if brace else line, f"joint {name!r}: expected '{{', "
                             f"found {_shown(brace)}")
        self.names.append(name)
        self.first[name] = line
        self.parents.append(self.stack[-1][0] if self.stack else -1)
        self.offsets.append(None)
        self.channels.append(None)
        self.lines.append(line)
        self.stack.append((len(self.names) - 1, line))
        self.i += 3

    def end_site(self, line: int) -> None:
        if not self.stack or self.stack[-1][0] < 0:
            raise self.error(line, "expected End Site inside a joint, found it outside")
        brace = self.peek(1)
        if brace is None or brace[0] != "{":
            raise self.error(brace[1] if brace else line, f"End Site: expected '{{', found "
                             f"{_shown(brace)}")
        self.stack.append((-1, line))
        self.end_offset = None
        self.i += 2

    def offset(self, line: int) -> None:
        if not self.stack:
            raise self.error(line, "expected OFFSET inside a joint, found it outside")
        values = []
        for k in (1, 2, 3):
            token = self.peek(k)
            if token is None or not NUMBER.match(token[0]) or not math.isfinite(float(token[0])):
                raise self.error(token[1] if token else line, "OFFSET: expected three "
                                 f"numbers, found {_shown(token)}")
            values.append(float(token[0]))
        owner = self.stack[-1][0]
        if (self.end_offset if owner < 0 else self.offsets[owner]) is not None:
            raise self.error(line, "expected one OFFSET per joint, found a second one")
        if owner < 0:
            self.end_offset = values
        else:
            self.offsets[owner] = values
        self.i += 4

    def channel_list(self, line: int) -> None:
        if not self.stack or self.stack[-1][0] < 0:
            raise self.error(line, "expected CHANNELS inside a joint, found it "
                             + ("in an End Site" if self.stack else "outside"))
        owner = self.stack[-1][0]
        if self.channels[owner] is not None:
            raise self.error(line, "expected one CHANNELS line per joint, found a second one")
        count_tok = self.peek(1)
        digits = count_tok[0] if count_tok else ""
        if not COUNT.match(digits) or len(digits) > 3 or int(digits) > 6:
            raise self.error(line, f"CHANNELS: expected a count from 0 to 6, found "
                             f"{_shown(count_tok)}")
        count = int(count_tok[0])
        listed: list[str] = []
        for k in range(count):
            entry = self.peek(2 + k)
            canonical = _CANONICAL.get(entry[0].lower()) if entry else None
            if canonical is None:
                raise self.error(entry[1] if entry else line, f"CHANNELS: expected {count} of "
                                 f"{', '.join(CHANNELS)}, found {_shown(entry)}")
            if canonical in listed:
                raise self.error(entry[1], f"CHANNELS: expected each channel once, found "
                                 f"{canonical} twice")
            listed.append(canonical)
        self.channels[owner] = tuple(listed)
        self.i += 2 + count

    def close(self, line: int) -> None:
        if not self.stack:
            raise self.error(line, "found '}' with no open joint")
        owner, opened = self.stack.pop()
        if owner < 0:
            if self.end_offset is None:
                raise self.error(line, f"End Site of line {opened}: expected OFFSET, found '}}'")
            self.ends.append((self.stack[-1][0], np.array(self.end_offset)))
        elif self.offsets[owner] is None:
            raise self.error(line, f"joint {self.names[owner]!r}: expected OFFSET, found '}}'")
        self.closed = not self.stack
        self.i += 1


def parse_hierarchy(header: str, source: str, motion_line: int) -> Hierarchy:
    """The skeleton of a BVH file's text before its MOTION line (``motion_line``)."""
    tokens = _tokens(header)
    if not tokens or tokens[0][0].upper() != "HIERARCHY":
        raise fail(source, tokens[0][1] if tokens else 1, "expected HIERARCHY (a BVH file), "
                   f"found {_shown(tokens[0] if tokens else None)}")
    parser = _Parser(tokens, source)
    parser.run()
    if not parser.names:
        raise fail(source, motion_line, "expected a ROOT joint before MOTION, found none")
    if parser.stack:
        owner, opened = parser.stack[-1]
        what = "End Site" if owner < 0 else f"joint {parser.names[owner]!r}"
        raise fail(source, motion_line, f"expected '}}' closing {what} (opened at line "
                   f"{opened}), found MOTION")
    return Hierarchy(tuple(parser.names), np.array(parser.parents, dtype=np.int64),
                     np.array(parser.offsets, dtype=np.float64),
                     tuple(c or () for c in parser.channels), tuple(parser.ends),
                     tuple(parser.lines))


@dataclass(frozen=True, eq=False)
class BvhFile:
    """A parsed BVH file, in its own units and degrees.

    names : (J,) joint names in file order (End Sites are not joints);  parents : (J,) int, -1
    for the root;  offsets : (J, 3) file units;  channels : each joint's channel names, as listed
    end_sites : (joint, (3,) offset) for every End Site;  lines : line of each joint's keyword
    frame_time : seconds;  fps : frames per second (1 / frame_time, snapped to a whole number
    when the file's precision cannot tell them apart);  values : (F, C) the frame rows
    """

    source: str
    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, np.ndarray], ...]
    lines: tuple[int, ...]
    frame_time: float
    fps: float
    values: np.ndarray

    @property
    def num_frames(self) -> int:
        return self.values.shape[0]

    @property
    def num_channels(self) -> int:
        return self.values.shape[1]

    def columns(self) -> list[int]:
        """First column of each joint's channels in ``values``."""
        return np.cumsum([0] + [len(c) for c in self.channels[:-1]]).tolist()

    def rest_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Rest positions of the joints (J, 3) and of the End Sites (E, 3), file units."""
        # parents come before children in a BVH file; a loop over Python floats, as numpy
        # row by row costs microseconds a joint
        offsets, points = self.offsets.tolist(), []
        for j, p in enumerate(self.parents.tolist()):
            base = points[p] if p >= 0 else (0.0, 0.0, 0.0)
            points.append([a + b for a, b in zip(offsets[j], base, strict=True)])
        rest = np.array(points, dtype=np.float64).reshape(-1, 3)
        ends = np.array([rest[j] + off for j, off in self.end_sites]).reshape(-1, 3)
        return rest, ends
