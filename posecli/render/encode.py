"""Pictures to bytes: PNG, JPEG, WebP and GIF with Pillow, MP4 with the FFmpeg that the
``imageio-ffmpeg`` wheel ships (``pip install 'posecli[video]'``).

Every encoder is deterministic (no time stamps, no encoder version strings where the format
allows leaving them out): the same frames give the same bytes.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterable

import numpy as np

from posecli.errors import PosecliError
from posecli.progress import counted

__all__ = ["ANIMATED", "STILL", "check_frame_rate", "encode_animation", "encode_png",
           "encode_still", "frame_durations", "require"]

STILL = ("png", "jpg", "jpeg", "webp", "gif")
ANIMATED = ("gif", "webp", "mp4")
PALETTE_PIXELS = 1 << 22  # pixels a GIF's palette is made from, at most
JPEG_QUALITY = 92
WEBP_QUALITY = 90


def require(fmt: str, target: str) -> None:
    """Fail early, in one line, when the library a format needs is not installed."""
    if fmt == "png":
        return
    try:
        import PIL  # noqa: F401
    except ImportError:
        raise PosecliError(f"{target}: pictures need Pillow: pip install Pillow") from None
    if fmt == "mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise PosecliError(f"{target}: MP4 output needs FFmpeg: pip install "
                               "'posecli[video]'") from None


def encode_png(image: np.ndarray) -> bytes:
    """image : (H, W, 3) uint8 -> PNG bytes: 8-bit RGB, every row with the Up filter (the
    difference from the row above: small numbers on smooth pictures), zlib level 4 (half
    the time of level 6 for 5 % more bytes).

    Written with zlib alone, so a still needs no Pillow import (a few tens of ms of start-up).
    """
    import struct
    import zlib

    h, w = image.shape[:2]
    rows = np.empty((h, 1 + 3 * w), dtype=np.uint8)
    rows[:, 0] = 2  # filter type Up
    flat = image.reshape(h, 3 * w)
    rows[0, 1:] = flat[0]
    np.subtract(flat[1:], flat[:-1], out=rows[1:, 1:])  # modulo 256, as PNG defines it

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8-bit RGB, no interlace
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(rows.tobytes(), 4)) + chunk(b"IEND", b""))


def encode_still(image: np.ndarray, fmt: str) -> bytes:
    """image : (H, W, 3) uint8 sRGB -> the bytes of one picture file."""
    if fmt == "mp4":
        return encode_animation([image], fmt, 1.0)
    if fmt == "png":
        return encode_png(np.ascontiguousarray(image, dtype=np.uint8))
    from PIL import Image

    pic = Image.fromarray(image)
    out = io.BytesIO()
    if fmt in ("jpg", "jpeg"):
        pic.save(out, format="JPEG", quality=JPEG_QUALITY)
    elif fmt == "webp":
        pic.save(out, format="WEBP", quality=WEBP_QUALITY, method=4)
    elif fmt == "gif":
        _palette(pic).save(out, format="GIF")
    else:  # pragma: no cover - the registry only routes the formats above here
        raise PosecliError(f"unknown picture format {fmt!r}")
    return out.getvalue()


def frame_durations(count: int, fps: float, unit_ms: int) -> list[int]:
    """Per-frame durations in ms, multiples of ``unit_ms``, whose running sums stay within
    half a unit of ``k / fps``: the mean frame time is exactly 1 / fps over the animation."""
    ends = np.rint(np.arange(1, count + 1) * 1000.0 / (fps * unit_ms)).astype(np.int64)
    steps = np.diff(ends, prepend=0) * unit_ms
    return [int(max(s, unit_ms)) for s in steps]


# The longest time a format can show one frame, in seconds: a GIF's delay is 16 bits of
# centiseconds, a WebP frame's 24 bits of milliseconds; posecli writes an MP4's rate as a
# fraction of denominator at most MP4_DENOMINATOR (30000/1001 for NTSC's 29.97 fps)
MP4_DENOMINATOR = 1001
LONGEST_FRAME = {"gif": 0xFFFF / 100, "webp": 0xFFFFFF / 1000, "mp4": float(MP4_DENOMINATOR)}
WEBP_LONGEST = (2**31 - 1) / 1000  # seconds: a WebP animation's time stamps are int32 ms


def check_frame_rate(fmt: str, fps: float, count: int, target: str) -> None:
    """One line when ``count`` frames at ``fps`` do not fit an animated ``fmt``."""
    longest = LONGEST_FRAME.get(fmt)
    if longest is None or count < 2:
        return
    # a frame's duration rounds to the format's unit: leave that unit of slack
    unit = {"gif": 0.01, "webp": 0.001, "mp4": 0.0}[fmt]
    if not fps * (longest - unit) >= 1:
        raise PosecliError(f"{target}: a .{fmt} shows a frame for at most {longest:g} s, "
                           f"found {1 / fps:.6g} s per frame (set another rate with --fps)")
    if fmt == "webp" and not count / fps <= WEBP_LONGEST:
        raise PosecliError(f"{target}: a .webp animation lasts at most {WEBP_LONGEST:g} s, "
                           f"found {count} frames of {1 / fps:.6g} s (set another rate with "
                           "--fps)")


def encode_animation(frames: Iterable[np.ndarray], fmt: str, fps: float, *,
                     target: str = "animation") -> bytes:
    """frames : (H, W, 3) uint8 pictures, shown at ``fps`` -> the bytes of one file
    (``target`` names it in messages)."""
    check_frame_rate(fmt, fps, 2, target)
    if fmt == "mp4":
        return _mp4(frames, fps, target)
    from PIL import Image

    frames = list(frames)
    pics = [Image.fromarray(f) for f in frames]
    out = io.BytesIO()
    if fmt == "gif":
        palette = _palette(Image.fromarray(_palette_sample(frames)))
        pics = [p.quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG)
                for p in counted(pics, "encoding", len(pics))]
        durations = frame_durations(len(pics), fps, 10)
        pics[0].save(out, format="GIF", save_all=True, append_images=pics[1:],
                     duration=durations, loop=0, disposal=1)
    elif fmt == "webp":
        durations = frame_durations(len(pics), fps, 1)
        pics[0].save(out, format="WEBP", save_all=True, append_images=pics[1:],
                     duration=durations, loop=0, quality=WEBP_QUALITY, method=4)
    else:  # pragma: no cover - the registry only routes the formats above here
        raise PosecliError(f"unknown animation format {fmt!r}")
    return out.getvalue()


def _palette_sample(frames: list[np.ndarray]) -> np.ndarray:
    """The pixels one palette for a whole animation is made from (no flicker): up to 4 frames
    across it, one above the other, every ``s``-th row and column of each so that they hold at
    most PALETTE_PIXELS (Pillow's median cut needs memory in proportion to them and fails with
    "quantization error" where it lacks it)."""
    picked = frames[:: max(1, len(frames) // 4)][:4]
    h, w = picked[0].shape[:2]
    step = max(1, math.ceil(math.sqrt(len(picked) * h * w / PALETTE_PIXELS)))
    return np.concatenate([f[::step, ::step] for f in picked])


def _palette(pic):
    """A 256-colour version of ``pic``, its palette made from ``pic`` itself."""
    from PIL import Image

    return pic.quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                        dither=Image.Dither.FLOYDSTEINBERG)


def _mp4(frames: Iterable[np.ndarray], fps: float, target: str) -> bytes:
    """H.264 in MP4 (yuv420p, the widely playable profile), through a temporary file."""
    import os
    import tempfile
    from fractions import Fraction

    import imageio_ffmpeg

    rate = Fraction(fps).limit_denominator(MP4_DENOMINATOR)
    it = iter(frames)
    first = next(it)
    h, w = first.shape[:2]
    if w % 2 or h % 2:
        raise PosecliError(f"{target}: MP4 (yuv420p) needs an even width and height, found "
                           f"{w}x{h}")
    with tempfile.TemporaryDirectory(prefix="posecli-mp4-") as tmp:
        path = os.path.join(tmp, "out.mp4")
        writer = imageio_ffmpeg.write_frames(
            path, (w, h), fps=float(rate), codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", quality=None, macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-r", f"{rate.numerator}/{rate.denominator}", "-crf", "20",
                           "-preset", "medium", "-movflags", "+faststart",
                           "-map_metadata", "-1", "-fflags", "+bitexact",
                           "-flags:v", "+bitexact"])
        try:
            _feed(writer, first, it)
        except OSError as exc:  # its message quotes FFmpeg's whole command line: one line
            raise PosecliError(f"{target}: FFmpeg stopped encoding "
                               f"({str(exc).splitlines()[0][:200]})") from None
        with open(path, "rb") as handle:
            return handle.read()


def _feed(writer, first: np.ndarray, rest: Iterable[np.ndarray]) -> None:
    """Send the frames to imageio-ffmpeg's generator and close it."""
    writer.send(None)
    try:
        writer.send(np.ascontiguousarray(first))
        for frame in rest:
            writer.send(np.ascontiguousarray(frame))
    finally:
        writer.close()
