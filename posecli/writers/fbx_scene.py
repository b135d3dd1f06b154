"""The parts of an FBX scene around its objects: Properties70, animation curves, GlobalSettings,
Documents, Definitions, Connections and Takes, as node lists for :mod:`fbx_binary`.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from posecli.writers.fbx_binary import Int64, Node
from posecli.writers.fbx_binary import node as n

__all__ = ["Ids", "anim_curve_node", "properties", "scene_sections"]

# FbxTime::EMode of the rates that have one; any other rate is eCustom (14) + CustomFrameRate.
_TIME_MODES = {120.0: 1, 100.0: 2, 60.0: 3, 50.0: 4, 48.0: 5, 30.0: 6, 25.0: 10, 24.0: 11,
               1000.0: 12, 96.0: 15, 72.0: 16}
_CUSTOM_MODE = 14
_LINEAR = 0x4  # KeyAttrFlags: linear interpolation between keys
_KEY_VERSION = 4008


class Ids:
    """Object ids: a fixed sequence, so the same rig gives the same bytes."""

    def __init__(self, start: int = 1_000_000) -> None:
        self._last = start

    def next(self) -> int:
        self._last += 1
        return self._last


def properties(items: list[tuple]) -> Node:
    """A ``Properties70`` node: one ``P`` per (name, type, label, flags, *values)."""
    return n("Properties70", children=[n("P", *item) for item in items])


def anim_curve_node(curve_node: int, label: str, curves: list[int], components: tuple,
                    keys: np.ndarray, values: np.ndarray) -> list[Node]:
    """An AnimationCurveNode and one AnimationCurve per component (``values`` (T, C)), keyed
    at ``keys`` (int64 ticks), linear between keys."""
    first = [("d|" + c, "Number", "", "A", float(values[0, i])) for i, c in enumerate(components)]
    out = [n("AnimationCurveNode", Int64(curve_node), f"{label}\x00\x01AnimCurveNode", "",
             children=[properties(first)])]
    for i, curve in enumerate(curves):
        column = np.ascontiguousarray(values[:, i], dtype=np.float32)
        out.append(n("AnimationCurve", Int64(curve), "\x00\x01AnimCurve", "", children=[
            n("Default", float(values[0, i])), n("KeyVer", _KEY_VERSION),
            n("KeyTime", np.ascontiguousarray(keys, dtype=np.int64)),
            n("KeyValueFloat", column),
            n("KeyAttrFlags", np.array([_LINEAR], dtype=np.int32)),
            n("KeyAttrDataFloat", np.zeros(4, dtype=np.float32)),
            n("KeyAttrRefCount", np.array([len(keys)], dtype=np.int32))]))
    return out


def _axes(up: str) -> list[tuple]:
    """Up, front and coordinate axes of a right-handed frame with ``up`` up and the body facing
    front (+Z in a Y-up file, -Y in a Z-up one)."""
    up_axis, front, front_sign = (1, 2, 1) if up == "y" else (2, 1, -1)
    return [("UpAxis", "int", "Integer", "", up_axis), ("UpAxisSign", "int", "Integer", "", 1),
            ("FrontAxis", "int", "Integer", "", front),
            ("FrontAxisSign", "int", "Integer", "", front_sign),
            ("CoordAxis", "int", "Integer", "", 0), ("CoordAxisSign", "int", "Integer", "", 1),
            ("OriginalUpAxis", "int", "Integer", "", up_axis),
            ("OriginalUpAxisSign", "int", "Integer", "", 1)]


def _global_settings(up: str, unit_cm: float, fps: float, start: int, stop: int) -> Node:
    mode = _TIME_MODES.get(round(fps, 6), _CUSTOM_MODE)
    return n("GlobalSettings", children=[n("Version", 1000), properties([
        *_axes(up),
        ("UnitScaleFactor", "double", "Number", "", unit_cm),
        ("OriginalUnitScaleFactor", "double", "Number", "", unit_cm),
        ("TimeMode", "enum", "", "", mode), ("TimeProtocol", "enum", "", "", 2),
        ("SnapOnFrameMode", "enum", "", "", 0),
        ("TimeSpanStart", "KTime", "Time", "", Int64(start)),
        ("TimeSpanStop", "KTime", "Time", "", Int64(stop)),
        ("CustomFrameRate", "double", "Number", "", fps)])])


def _definitions(objects: list[Node]) -> Node:
    counts = Counter(obj[0] for obj in objects)
    types = [n("ObjectType", "GlobalSettings", children=[n("Count", 1)])]
    types += [n("ObjectType", kind, children=[n("Count", count)])
              for kind, count in counts.items()]
    return n("Definitions", children=[n("Version", 100), n("Count", 1 + len(objects)), *types])


def _connections(links: list[tuple]) -> Node:
    return n("Connections", children=[
        n("C", "OO", Int64(child), Int64(parent)) if prop is None
        else n("C", "OP", Int64(child), Int64(parent), prop)
        for child, parent, prop in links])


def scene_sections(objects: list[Node], links: list[tuple], *, up: str, unit_cm: float,
                   fps: float, start: int, stop: int) -> list[Node]:
    """The top-level nodes after the header: ``links`` are (child id, parent id, property name
    or None); ``unit_cm`` centimetres per file unit; ``start``/``stop`` the animation's ticks."""
    take = "posecli"
    document = n("Document", Int64(1), "Scene", "Scene", children=[
        properties([("SourceObject", "object", "", ""),
                    ("ActiveAnimStackName", "KString", "", "", take)]),
        n("RootNode", Int64(0))])
    return [
        _global_settings(up, unit_cm, fps, start, stop),
        n("Documents", children=[n("Count", 1), document]),
        n("References"),
        _definitions(objects),
        n("Objects", children=objects),
        _connections(links),
        n("Takes", children=[n("Current", take), n("Take", take, children=[
            n("FileName", f"{take}.tak"), n("LocalTime", Int64(start), Int64(stop)),
            n("ReferenceTime", Int64(start), Int64(stop))])]),
    ]
