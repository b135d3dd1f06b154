"""Pictures of a whole sequence: the stage planned once on the bounding box of every frame
(so the camera does not swim and the floor stays put), then one picture per frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

import numpy as np

from posecli.render.options import RenderOptions
from posecli.render.scene import bounds_of, plan_stage, render_frame

__all__ = ["render_picture", "render_sequence"]

Frames = Iterable[tuple[np.ndarray, np.ndarray | None]]  # (vertices (V, 3), joints (J, 3))


def render_sequence(posed: Callable[[], Frames], count: int, faces: np.ndarray,
                    options: RenderOptions, *, parents: np.ndarray | None = None,
                    names: tuple[str, ...] | None = None, two_sided: bool = False
                    ) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 pictures of ``count`` frames.

    posed : called twice (bounds, then pictures), each time yielding the frames in order; a
    single posed frame with ``count`` > 1 is a turntable: the same body from an orbiting camera
    """
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    frames = 0
    for vertices, _ in posed():
        box = bounds_of(vertices)
        lo, hi = np.minimum(lo, box[0]), np.maximum(hi, box[1])
        frames += 1
    stage = plan_stage(np.stack([lo, hi]), options, count)
    if frames == 1 and count > 1:
        vertices, joints = next(iter(posed()))
        for k in range(count):
            yield render_frame(vertices, faces, stage, options, k, joints=joints,
                               parents=parents, names=names, two_sided=two_sided)[0]
        return
    for k, (vertices, joints) in enumerate(posed()):
        yield render_frame(vertices, faces, stage, options, k, joints=joints, parents=parents,
                           names=names, two_sided=two_sided)[0]


def render_picture(vertices: np.ndarray, faces: np.ndarray, options: RenderOptions | None = None,
                   *, joints: np.ndarray | None = None, parents: np.ndarray | None = None,
                   names: tuple[str, ...] | None = None) -> np.ndarray:
    """One picture of one posed mesh -> (H, W, 3) uint8 sRGB.

    vertices : (V, 3) metres, Y up, the body facing +Z;  faces : (F, 3) counter-clockwise from
    outside;  joints : (J, 3) and parents : (J,) for ``options.skeleton``
    """
    options = options or RenderOptions()
    frame = [(np.asarray(vertices, dtype=np.float64), joints)]
    return next(render_sequence(lambda: frame, 1, np.asarray(faces), options, parents=parents,
                                names=names))
