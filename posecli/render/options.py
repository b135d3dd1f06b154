"""What a picture looks like: view, size, colours, overlays; parsed from command-line text.
"""

from __future__ import annotations

from dataclasses import dataclass

from posecli.errors import PosecliError
from posecli.render.camera import VIEWS

__all__ = ["COLOURS", "RenderOptions", "parse_colour", "parse_size", "parse_view"]

MIN_SIDE, MAX_SIDE = 16, 8192
COLOURS = {
    "white": (255, 255, 255), "black": (0, 0, 0), "grey": (128, 128, 128),
    "gray": (128, 128, 128), "light": (236, 238, 241), "dark": (38, 41, 46),
    "blue": (214, 226, 240), "beige": (240, 234, 222),
}
TURNTABLE_FRAMES, TURNTABLE_FPS = 60, 30.0


@dataclass(frozen=True)
class RenderOptions:
    """view : (yaw, pitch) degrees, or None for a turntable (an orbit from the three-quarter
    view);  background : sRGB 0-255;  skeleton : "none", "bones" or "labels";
    supersample : samples per pixel side (0: chosen from the size)"""

    view: tuple[float, float] | None = VIEWS["three-quarter"]
    width: int = 1024
    height: int = 1024
    background: tuple[int, int, int] = COLOURS["light"]
    skeleton: str = "none"
    wireframe: bool = False
    perspective: bool = True
    floor: bool = True
    supersample: int = 0

    @property
    def turntable(self) -> bool:
        return self.view is None

    @property
    def samples(self) -> int:
        if self.supersample:
            return self.supersample
        return 3 if max(self.width, self.height) <= 256 else 2

    @classmethod
    def from_text(cls, *, view: str | None = None, size: str | None = None,
                  background: str | None = None, skeleton: str | None = None,
                  wireframe: bool = False, camera: str | None = None) -> RenderOptions:
        """Options from their command-line spelling (None: the default)."""
        kwargs: dict = {"wireframe": bool(wireframe)}
        if view is not None:
            kwargs["view"] = parse_view(view)
        if size is not None:
            kwargs["width"], kwargs["height"] = parse_size(size)
        if background is not None:
            kwargs["background"] = parse_colour(background)
        if skeleton is not None:
            if skeleton not in ("none", "bones", "labels"):
                raise PosecliError(f"--skeleton: expected none, bones or labels, found "
                                   f"{skeleton!r}")
            kwargs["skeleton"] = skeleton
        if camera is not None:
            if camera not in ("perspective", "ortho"):
                raise PosecliError(f"--camera: expected perspective or ortho, found {camera!r}")
            kwargs["perspective"] = camera == "perspective"
        return cls(**kwargs)


def parse_view(text: str) -> tuple[float, float] | None:
    """A view name, ``turntable`` (None), or ``YAW,PITCH`` in degrees (pitch within +-90)."""
    name = text.strip().lower()
    if name == "turntable":
        return None
    if name in VIEWS:
        return VIEWS[name]
    parts = name.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        yaw, pitch = float(parts[0]), float(parts[1])
    except ValueError:
        raise PosecliError(f"--view: expected {', '.join(VIEWS)}, turntable or YAW,PITCH in "
                           f"degrees, found {text!r}") from None
    if not (abs(yaw) < 1e6 and -90 <= pitch <= 90):
        raise PosecliError(f"--view: expected a pitch within -90..90 degrees and a finite yaw, "
                           f"found {text!r}")
    return yaw, pitch


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` or ``SIDE`` in pixels, each side within 16..8192."""
    parts = text.strip().lower().split("x")
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        width, height = int(parts[0]), int(parts[-1])
    except ValueError:
        raise PosecliError(f"--size: expected WIDTHxHEIGHT in pixels (e.g. 1024x768), found "
                           f"{text!r}") from None
    if not (MIN_SIDE <= width <= MAX_SIDE and MIN_SIDE <= height <= MAX_SIDE):
        raise PosecliError(f"--size: expected each side within {MIN_SIDE}..{MAX_SIDE} pixels, "
                           f"found {width}x{height}")
    return width, height


def parse_colour(text: str) -> tuple[int, int, int]:
    """A colour name, ``#rrggbb`` or ``R,G,B`` (0-255)."""
    name = text.strip().lower()
    if name in COLOURS:
        return COLOURS[name]
    try:
        if name.startswith("#") and len(name) == 7:
            rgb = tuple(int(name[k:k + 2], 16) for k in (1, 3, 5))
        else:
            rgb = tuple(int(p) for p in name.split(","))
        if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
            raise ValueError
    except ValueError:
        raise PosecliError(f"--background: expected a colour name ({', '.join(COLOURS)}), "
                           f"#rrggbb or R,G,B, found {text!r}") from None
    return rgb  # type: ignore[return-value]
