"""The objects of a binary FBX file that make a skeleton animation, tied by their connections.

What is read: ``GlobalSettings`` (axes, ``UnitScaleFactor``, ``TimeMode`` and
``CustomFrameRate``), the ``Model`` objects and their ``Properties70``, the ``Connections``
(``OO`` child to parent, ``OP`` child to a parent's property), and the animation objects:
``AnimationStack`` <- ``AnimationLayer`` <- ``AnimationCurveNode`` (``OP`` to a Model's
``Lcl Translation``, ``Lcl Rotation`` or ``Lcl Scaling``, its defaults in ``d|X d|Y d|Z``) <-
``AnimationCurve`` (``OP`` to ``d|X`` etc.). The stack played is the one ``Takes`` names as
current, else the first with curves; of its layers, the first one that animates a joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.readers.fbx_binary import Array, Node
from posecli.readers.fbx_curves import TICKS_PER_SECOND, evaluate_curve, key_attributes

__all__ = ["CHANNELS", "Curve", "Scene", "frame_rate", "frame_ticks", "read_scene"]

CHANNELS = ("Lcl Translation", "Lcl Rotation", "Lcl Scaling")
JOINT_TYPES = ("LimbNode", "Limb", "Root")
# FbxTime::EMode -> frames per second (0, the default mode, is 30 in the FBX SDK; 14 is custom)
_TIME_MODES = {0: 30.0, 1: 120.0, 2: 100.0, 3: 60.0, 4: 50.0, 5: 48.0, 6: 30.0, 7: 30.0,
               8: 30000 / 1001, 9: 30000 / 1001, 10: 25.0, 11: 24.0, 12: 1000.0,
               13: 24000 / 1001, 15: 96.0, 16: 72.0, 17: 60000 / 1001, 18: 120000 / 1001}


@dataclass(frozen=True, eq=False)
class Curve:
    """One animation curve: key times (K,) ticks, values (K,), per-key flags and data."""

    times: np.ndarray
    values: np.ndarray
    flags: np.ndarray
    data: np.ndarray

    def at(self, ticks: np.ndarray) -> np.ndarray:
        return evaluate_curve(self.times, self.values, self.flags, self.data, ticks)


@dataclass(frozen=True, eq=False)
class Scene:
    """The parts of a file a skeleton animation needs.

    settings : GlobalSettings properties;  models : id -> (name, type, properties)
    parent : model id -> parent model id (models under the scene root are absent)
    stacks : names of the animation stacks;  stack : the one played (or None)
    span : (start, stop) ticks of that stack;  animated : (model id, channel) -> 3 entries,
    each a :class:`Curve` or a float (the curve node's default) or None
    """

    source: str
    version: int
    creator: str
    settings: dict
    models: dict
    parent: dict
    stacks: tuple[str, ...]
    stack: str | None
    span: tuple[int, int] | None
    animated: dict

    def joints(self) -> list[int]:
        return [m for m, (_, kind, _) in self.models.items() if kind in JOINT_TYPES]


def properties(node: Node | None) -> dict:
    """``Properties70`` (or a node without it) -> {name: value or tuple of values}."""
    table = node.child("Properties70") if node is not None else None
    out = {}
    for p in table.children if table is not None else ():
        if p.name == "P" and len(p.props) >= 4 and isinstance(p.props[0], str):
            values = p.props[4:]
            out[p.props[0]] = values[0] if len(values) == 1 else tuple(values)
    return out


def _object_name(node: Node) -> str:
    raw = node.props[1] if len(node.props) > 1 and isinstance(node.props[1], str) else ""
    return raw.split("\x00\x01", 1)[0]


def _connections(top: dict, source: str) -> list[tuple[str, int, int, str]]:
    out = []
    for c in top["Connections"].all("C") if "Connections" in top else ():
        p = c.props
        if len(p) < 3 or p[0] not in ("OO", "OP") or not all(isinstance(x, int) for x in p[1:3]):
            raise PosecliError(f"{source}: byte {c.offset:,}: a connection: expected 'OO' or "
                               f"'OP' and two object ids, found {p[:3]!r}")
        out.append((p[0], p[1], p[2], p[3] if len(p) > 3 and isinstance(p[3], str) else ""))
    return out


def _model_parents(models: dict, links, source: str) -> dict:
    parent = {}
    for kind, child, up, _ in links:
        if kind == "OO" and child in models and up in models:
            parent[child] = up
    for start in parent:  # a chain of parents longer than the models has come round a cycle
        seen, m = set(), start
        while m in parent:
            if m in seen:
                raise PosecliError(f"{source}: Connections: model {models[m][0]!r} is its own "
                                   "ancestor (a cycle of parent connections)")
            seen.add(m)
            m = parent[m]
    return parent


def _curve(node: Node, source: str) -> Curve:
    def array(name: str) -> np.ndarray:
        child = node.child(name)
        if child is None or not child.props or not isinstance(child.props[0], Array):
            raise PosecliError(f"{source}: AnimationCurve at byte {node.offset:,}: expected "
                               f"an array {name!r}, found none")
        return child.props[0].decode("FBX_KEYS")

    times = array("KeyTime")
    values = array("KeyValueFloat") if node.child("KeyValueFloat") else array("KeyValueDouble")
    if len(values) != len(times) or not len(times):
        raise PosecliError(f"{source}: AnimationCurve at byte {node.offset:,}: expected as many "
                           f"KeyValueFloat as KeyTime (at least one), found {len(values)} and "
                           f"{len(times)}")
    if np.any(np.diff(times) <= 0) or not np.isfinite(values).all():
        raise PosecliError(f"{source}: AnimationCurve at byte {node.offset:,}: expected "
                           "increasing key times and finite values")
    flags = array("KeyAttrFlags") if node.child("KeyAttrFlags") else np.array([4])
    data = array("KeyAttrDataFloat") if node.child("KeyAttrDataFloat") else np.zeros(4, "<f4")
    refs = array("KeyAttrRefCount") if node.child("KeyAttrRefCount") else np.array([len(times)])
    if len(flags) == 0 or len(data) != 4 * len(flags) or len(refs) != len(flags):
        raise PosecliError(f"{source}: AnimationCurve at byte {node.offset:,}: expected 4 "
                           "KeyAttrDataFloat and one KeyAttrRefCount per KeyAttrFlags, found "
                           f"{len(data)}, {len(refs)} for {len(flags)}")
    per_key = key_attributes(flags, data, refs, len(times))
    return Curve(times.astype(np.int64), values.astype(np.float64), *per_key)


def _stack(objects: dict, top: dict) -> tuple[tuple[str, ...], int | None]:
    stacks = {i: _object_name(n) for i, n in objects.items() if n.name == "AnimationStack"}
    takes = top.get("Takes")
    current = takes.child("Current") if takes is not None else None
    wanted = current.props[0] if current is not None and current.props else None
    ordered = sorted(stacks, key=lambda i: stacks[i] != wanted)  # the current take first
    return tuple(stacks.values()), next(iter(ordered), None)


def _animation(objects: dict, links, models: dict, stack: int | None, source: str) -> dict:
    if stack is None:
        return {}
    children: dict[int, list] = {}
    targets: dict[int, list] = {}  # curve node -> the (model, channel) it animates
    for kind, child, up, prop in links:
        children.setdefault(up, []).append((child, prop))
        if kind == "OP" and up in models and prop in CHANNELS:
            targets.setdefault(child, []).append((up, prop))

    def of_type(parent: int, name: str) -> list[tuple[int, str]]:
        return [(c, prop) for c, prop in children.get(parent, ())
                if c in objects and objects[c].name == name]

    keys = 0
    for layer, _ in of_type(stack, "AnimationLayer"):
        found = {}
        for node_id, _ in of_type(layer, "AnimationCurveNode"):
            defaults = properties(objects[node_id])
            entries: list = [defaults.get(f"d|{a}") for a in "XYZ"]
            for curve_id, prop in of_type(node_id, "AnimationCurve"):
                if prop in ("d|X", "d|Y", "d|Z"):
                    curve = _curve(objects[curve_id], source)
                    entries["XYZ".index(prop[2])] = curve
                    keys += len(curve.times)
                    limits.check("FBX_KEYS", keys, f"{source}: animation keys")
            found.update({target: entries for target in targets.get(node_id, ())})
        if found:
            return found
    return {}


def _span(objects: dict, stack: int | None, animated: dict) -> tuple[int, int] | None:
    times = [c.times for entries in animated.values() for c in entries if isinstance(c, Curve)]
    keyed = (int(min(t[0] for t in times)), int(max(t[-1] for t in times))) if times else None
    if stack is None:
        return keyed
    props = properties(objects[stack])
    start, stop = props.get("LocalStart", 0), props.get("LocalStop", 0)
    if isinstance(start, int) and isinstance(stop, int) and stop > start:
        return start, stop
    return keyed


def read_scene(version: int, nodes: list[Node], source: str) -> Scene:
    """The skeleton-animation parts of a parsed file."""
    top = {n.name: n for n in nodes}
    if "Objects" not in top:
        raise PosecliError(f"{source}: expected an 'Objects' node, found none")
    objects = {}
    for n in top["Objects"].children:
        if n.props and isinstance(n.props[0], int):
            objects[n.props[0]] = n
    models = {i: (_object_name(n), n.props[2] if len(n.props) > 2 else "", properties(n))
              for i, n in objects.items() if n.name == "Model"}
    links = _connections(top, source)
    parent = _model_parents(models, links, source)
    names, stack = _stack(objects, top)
    animated = _animation(objects, links, models, stack, source)
    creator = top["Creator"].props[0] if "Creator" in top and top["Creator"].props else ""
    return Scene(source, version, str(creator), properties(top.get("GlobalSettings")), models,
                 parent, names, _object_name(objects[stack]) if stack is not None else None,
                 _span(objects, stack, animated), animated)


def frame_rate(settings: dict) -> float:
    """Frames per second of the file's time mode (its CustomFrameRate for mode 14)."""
    mode = settings.get("TimeMode", 0)
    custom = settings.get("CustomFrameRate", -1.0)
    if mode == 14 and isinstance(custom, float) and 0 < custom < 1e6:
        return custom
    return _TIME_MODES.get(mode, 30.0)


def frame_ticks(span: tuple[int, int] | None, fps: float, source: str) -> np.ndarray:
    """The frame times of a span at ``fps``, in ticks (one frame for no span)."""
    if span is None:
        return np.zeros(1, dtype=np.int64)
    start, stop = span
    count = int(np.floor((stop - start) * fps / TICKS_PER_SECOND + 1e-6)) + 1
    seconds = (stop - start) / TICKS_PER_SECOND
    limits.check("FRAMES", count, f"{source}: animation stack of {seconds:.6g} s at {fps:g} fps: "
                 "frames")
    return start + np.round(np.arange(count) * (TICKS_PER_SECOND / fps)).astype(np.int64)
