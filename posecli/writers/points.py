"""Writers for named points (posed joints, keypoints): JSON, NPY and CSV."""

from __future__ import annotations

import io
import json
from collections.abc import Sequence

import numpy as np


def export_points(names: Sequence[str], points: np.ndarray, fmt: str) -> bytes:
    """names : K names;  points : (K, 3) float, metres  ->  file bytes in ``fmt``.

    ``json``: ``{"units": "m", "points": {name: [x, y, z], ...}}`` in order;
    ``npy``: a structured array with fields ``name`` (str) and ``position`` ((3,) float32),
    readable with ``np.load(path)`` (no pickle); ``csv``: ``name,x,y,z`` lines under a header
    (a name with a comma, quote or newline quoted as RFC 4180 says).
    """
    pts = np.asarray(points, dtype=np.float64)
    if fmt == "json":
        rows = [f"  {json.dumps(n)}: [{p[0]:.9g}, {p[1]:.9g}, {p[2]:.9g}]"
                for n, p in zip(names, pts, strict=True)]
        return ('{"units": "m", "points": {\n' + ",\n".join(rows) + "\n}}\n").encode()
    if fmt == "npy":
        width = max((len(n) for n in names), default=1)
        rec = np.empty(len(names), dtype=[("name", f"<U{width}"), ("position", "<f4", (3,))])
        rec["name"] = list(names)
        rec["position"] = pts
        buf = io.BytesIO()
        np.save(buf, rec, allow_pickle=False)
        return buf.getvalue()
    if fmt == "csv":
        import csv

        buf = io.StringIO()  # RFC 4180 quoting: names with commas, quotes or newlines
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["name", "x", "y", "z"])
        writer.writerows([n, f"{p[0]:.9g}", f"{p[1]:.9g}", f"{p[2]:.9g}"]
                         for n, p in zip(names, pts, strict=True))
        return buf.getvalue().encode()
    raise ValueError(f"unknown point format {fmt!r}")


def export_point_frames(names: Sequence[str], points: np.ndarray, fmt: str,
                        fps: float | None = None) -> bytes:
    """names : K names;  points : (F, K, 3) float, metres  ->  one file of every frame.

    ``json``: ``{"units": "m", "fps": ..., "names": [...], "frames": [{name: [x, y, z]}, ...]}``;
    ``npy``: a plain ``(F, K, 3)`` float32 array (the names in the layout or the model);
    ``csv``: ``frame,name,x,y,z`` rows. :mod:`posecli.readers.keypoints` reads all three.
    """
    pts = np.asarray(points, dtype=np.float64)
    if fmt == "json":
        frames = [",\n".join(f"  {json.dumps(n)}: [{p[0]:.9g}, {p[1]:.9g}, {p[2]:.9g}]"
                             for n, p in zip(names, frame, strict=True)) for frame in pts]
        head = {"units": "m", **({"fps": fps} if fps else {}), "names": list(names)}
        return (json.dumps(head)[:-1] + ', "frames": [\n'
                + ",\n".join("{\n" + f + "\n}" for f in frames) + "\n]}\n").encode()
    if fmt == "npy":
        buf = io.BytesIO()
        np.save(buf, pts.astype(np.float32), allow_pickle=False)
        return buf.getvalue()
    if fmt == "csv":
        import csv

        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["frame", "name", "x", "y", "z"])
        writer.writerows([t, n, f"{p[0]:.9g}", f"{p[1]:.9g}", f"{p[2]:.9g}"]
                         for t, frame in enumerate(pts) for n, p in zip(names, frame,
                                                                        strict=True))
        return buf.getvalue().encode()
    raise ValueError(f"unknown point format {fmt!r}")


POINT_FORMATS = ("json", "npy", "csv")
