"""HDR captures from file: OpenEXR (:mod:`ibl_dr.core.exr`) or Radiance RGBE (``.hdr``/``.pic``).

Both come back as float32 ``(H, W, 3)`` linear radiance with a :class:`~ibl_dr.core.exr.PixelReport`
and the same non-finite / negative policies. The format is told by the file's magic bytes, not
its name. RGBE is decoded by Mitsuba's ``Bitmap`` (already in the stack, C++; imageio has no RGBE
reader of its own without a FreeImage download); it stores a shared 8-bit exponent, so a channel
under 1/256 of its pixel's brightest is lost — the format's own limit, stated in docs/OWN_DATA.md.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ibl_dr.core.exr import (
    ExrError,
    NegativePolicy,
    NonfinitePolicy,
    PixelReport,
    _open_exr,
    checked_pixels,
    read_exr_rgb_with_report,
    rgb_layer,
)
from ibl_dr.core.io import atomic_path

#: The first bytes of each supported format.
EXR_MAGIC = b"\x76\x2f\x31\x01"
RGBE_MAGIC = (b"#?RADIANCE", b"#?RGBE")


def _kind(path: Path) -> str:
    """``"exr"`` or ``"rgbe"`` by magic bytes; :class:`ExrError` naming the file otherwise."""
    if not path.is_file():
        raise ExrError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(16)
    if head.startswith(EXR_MAGIC):
        return "exr"
    if head.startswith(RGBE_MAGIC):
        return "rgbe"
    if head.startswith((b"\x89PNG", b"\xff\xd8")):
        raise ExrError(
            f"{path}: an 8-bit image (PNG/JPEG), but linear HDR radiance is required here "
            "(OpenEXR or Radiance .hdr; an 8-bit capture clips the sun and the sky)"
        )
    raise ExrError(f"{path}: neither an OpenEXR nor a Radiance RGBE (.hdr) file")


def _rgbe_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` from a Radiance header's resolution line (``-Y H +X W`` and its variants)."""
    with open(path, "rb") as f:
        for _ in range(64):
            line = f.readline(4096).decode("ascii", "replace").strip()
            m = re.fullmatch(r"([-+])([XY]) (\d+) ([-+])([XY]) (\d+)", line)
            if m:
                a, b = int(m.group(3)), int(m.group(6))
                return (b, a) if m.group(2) == "Y" else (a, b)
    raise ExrError(f"{path}: Radiance header has no resolution line")


def hdr_size(path: str | os.PathLike[str]) -> tuple[int, int]:
    """``(W, H)`` of an HDR capture from its header (the RGB part's data window for EXR)."""
    p = Path(path)
    if _kind(p) == "rgbe":
        return _rgbe_size(p)
    part, _ = rgb_layer(p)
    window = _open_exr(p, header_only=True).header(part)["dataWindow"]
    (x0, y0), (x1, y1) = (np.asarray(v).tolist() for v in window)
    return int(x1 - x0 + 1), int(y1 - y0 + 1)


def _read_rgbe(path: Path) -> np.ndarray:
    import mitsuba as mi

    try:
        bmp = mi.Bitmap(str(path))
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False)
    except RuntimeError as exc:
        raise ExrError(f"{path}: not a readable Radiance RGBE file ({exc})") from exc
    return np.array(bmp, dtype=np.float32, copy=True)


def read_hdr_with_report(
    path: str | os.PathLike[str],
    *,
    nonfinite: NonfinitePolicy = "raise",
    negative: NegativePolicy = "raise",
) -> tuple[np.ndarray, PixelReport, str]:
    """An HDR capture as float32 ``(H, W, 3)``, its pixel report, and where the pixels came
    from (``"RGBE"``, or the EXR part/layer). :class:`ExrError` (a ``ValueError``) naming the
    file for anything unreadable; policies as :func:`ibl_dr.core.exr.read_exr_with_report`."""
    p = Path(path)
    if _kind(p) == "exr":
        return read_exr_rgb_with_report(p, nonfinite=nonfinite, negative=negative)
    image = _read_rgbe(p)
    return image, checked_pixels(image, ("R", "G", "B"), p, nonfinite, negative), "RGBE"


def write_rgbe(path: str | os.PathLike[str], image: np.ndarray) -> None:
    """Write ``(H, W, 3)`` linear radiance as a Radiance ``.hdr`` (atomically)."""
    import mitsuba as mi

    with atomic_path(Path(path)) as tmp:
        mi.Bitmap(np.ascontiguousarray(image, dtype=np.float32)).write(
            str(tmp), mi.Bitmap.FileFormat.RGBE
        )
