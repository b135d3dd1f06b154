"""Drawings over a picture with Pillow: the skeleton (bones, joints, names) and text labels.
"""

from __future__ import annotations

import numpy as np

from posecli.render.camera import Camera

__all__ = ["draw_skeleton", "font", "label"]

BONE = (232, 120, 30)
JOINT = (250, 250, 250)
OUTLINE = (30, 30, 30)


def font(size: int = 11):
    """Pillow's built-in font (compiled into Pillow: nothing is read or downloaded); the
    bitmap one where Pillow was built without FreeType."""
    from PIL import ImageFont, features

    if features.check("freetype2"):
        return ImageFont.load_default(size=size)
    return ImageFont.load_default_imagefont()


def draw_skeleton(image: np.ndarray, camera: Camera, joints: np.ndarray, parents: np.ndarray,
                  names: tuple[str, ...] | None = None) -> np.ndarray:
    """Bones as lines from each joint to its parent, joints as dots, over everything.

    image : (H, W, 3) uint8;  joints : (J, 3) world metres;  parents : (J,) int, -1 at roots
    names : joint names to write beside the dots, or None
    """
    from PIL import Image, ImageDraw

    pic = Image.fromarray(image)
    draw = ImageDraw.Draw(pic)
    xy, _ = camera.project(joints)
    width = max(1, round(min(camera.width, camera.height) / 300))
    dot = width + 1
    for j, parent in enumerate(parents):
        if parent >= 0:
            draw.line([tuple(xy[parent]), tuple(xy[j])], fill=OUTLINE, width=width + 2)
    for j, parent in enumerate(parents):
        if parent >= 0:
            draw.line([tuple(xy[parent]), tuple(xy[j])], fill=BONE, width=width)
    for x, y in xy:
        draw.ellipse([x - dot, y - dot, x + dot, y + dot], fill=JOINT, outline=OUTLINE)
    if names is not None:
        face = font()
        for (x, y), name in zip(xy, names, strict=False):
            draw.text((x + dot + 2, y - 6), name, fill=OUTLINE, font=face, stroke_width=2,
                      stroke_fill=(255, 255, 255))
    return np.asarray(pic)


def label(image: np.ndarray, text: str, *, colour=(40, 40, 40)) -> np.ndarray:
    """``text`` in the top-left corner of ``image`` (H, W, 3) uint8, on a light band."""
    from PIL import Image, ImageDraw

    pic = Image.fromarray(image)
    draw = ImageDraw.Draw(pic)
    face = font()
    box = draw.textbbox((0, 0), text, font=face)
    draw.rectangle([0, 0, min(box[2] + 6, pic.width), box[3] + 4], fill=(255, 255, 255))
    draw.text((3, 2), text, fill=colour, font=face)
    return np.asarray(pic)
