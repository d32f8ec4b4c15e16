"""Camera frames for the per-frame estimate: a file as linear radiance and a saturation mask.

Formats (chosen by the file's extension, case-insensitive):

``.exr`` — linear, scene-referred radiance (``source = "exr"``)
    Read by :func:`ibl_dr.core.exr.read_exr` with its default policy: NaN/inf or negative values
    raise an :class:`ibl_dr.core.exr.ExrError` naming the file (nothing is repaired). RGB or RGBA
    (alpha dropped); a one-channel file is refused. No pixel is flagged saturated: an EXR carries no
    clipping level.
``.png``, ``.jpg``, ``.jpeg`` — 8-bit sRGB (``source = "srgb8"``)
    Code values ``v`` ∈ {0 … 255} are decoded by colour-science's sRGB EOTF,
    ``I = colour.cctf_decoding(v / 255, function="sRGB")`` — radiance relative to the camera's
    clipping level (1 at code 255), not calibrated. A pixel is **saturated** when any channel is
    at code 255: its true radiance is unknown (≥ what it says), so the estimate must not use it.
    (JPEG ringing can leave clipped regions at 254 in places; those are not flagged.) RGB, RGBA
    (alpha dropped) and palette images are accepted; grey images are refused (the estimate
    needs RGB). 16-bit PNGs are refused: their transfer function is not standardised (linear
    or sRGB are both common), and Pillow would silently truncate a 16-bit RGB PNG to 8 bits,
    so the bit depth is read from the PNG header before decoding.

Every error names the file: :class:`FileNotFoundError` for a missing file, :class:`ValueError`
for an unknown extension, an unreadable or corrupt file, a grey or 16-bit image, or a frame
whose ``(H, W)`` is not ``expect_hw`` (the scene camera's).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.exr import read_exr

__all__ = ["FRAME_SUFFIXES", "Frame", "read_frame"]

#: Extension → :attr:`Frame.source`.
FRAME_SUFFIXES = {".exr": "exr", ".png": "srgb8", ".jpg": "srgb8", ".jpeg": "srgb8"}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    ``I`` ``(H, W, 3)`` float64: linear radiance (the capture's unit for EXR; relative to the
    clipping level for 8-bit sRGB), never clipped. ``saturated`` ``(H, W)`` bool: pixels whose
    radiance is unknown because a channel clipped. ``source``: ``"exr"``, ``"srgb8"`` or
    ``"array"`` (made in memory, :meth:`from_array`). ``path``: the file, ``None`` for an array.
    """

    I: np.ndarray
    saturated: np.ndarray
    source: str
    path: Path | None = None

    def __post_init__(self):
        I, sat = np.asarray(self.I), np.asarray(self.saturated)
        if I.ndim != 3 or I.shape[2] != 3 or I.dtype != np.float64:
            raise ValueError(
                f"{self.name}: Frame.I must be (H, W, 3) float64, got {I.dtype} {I.shape}"
            )
        if sat.shape != I.shape[:2] or sat.dtype != np.bool_:
            raise ValueError(
                f"{self.name}: Frame.saturated must be a {I.shape[:2]} bool mask, "
                f"got {sat.dtype} {sat.shape}"
            )

    @property
    def name(self) -> str:
        """The file name, or ``"<array>"``."""
        return str(self.path) if self.path is not None else "<array>"

    @property
    def hw(self) -> tuple[int, int]:
        """``(H, W)`` in pixels."""
        return self.I.shape[0], self.I.shape[1]

    @classmethod
    def from_array(cls, I, saturated=None) -> Frame:
        """A frame from linear radiance ``I`` ``(H, W, 3)`` (any real dtype; converted to
        float64, not copied when it is float64 already) and an optional ``(H, W)`` bool
        ``saturated`` mask (default: none)."""
        a = np.asarray(I)
        if a.dtype.kind not in "biuf" or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(
                f"<array>: a frame must be (H, W, 3) real numbers, got {a.dtype} {a.shape}"
            )
        sat = np.zeros(a.shape[:2], bool) if saturated is None else np.asarray(saturated)
        return cls(I=a.astype(np.float64, copy=False), saturated=sat, source="array")


def read_frame(path, *, expect_hw: tuple[int, int] | None = None) -> Frame:
    """Read a camera frame (formats and errors: module docstring).

    ``expect_hw``: the ``(H, W)`` the frame must have (the scene camera's, i.e. its
    ``resolution`` reversed); ``None`` accepts any size."""
    p = Path(path)
    kind = FRAME_SUFFIXES.get(p.suffix.lower())
    if kind is None:
        known = ", ".join(FRAME_SUFFIXES)
        raise ValueError(f"{p}: unknown frame format {p.suffix!r}; expected one of {known}")
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    if not p.is_file():
        raise ValueError(f"{p}: not a file")
    I, saturated = _read_exr_frame(p) if kind == "exr" else _read_srgb8_frame(p)
    if expect_hw is not None and I.shape[:2] != tuple(expect_hw):
        (h, w), (eh, ew) = I.shape[:2], expect_hw
        raise ValueError(
            f"{p}: frame is {w}×{h} px (array shape {I.shape}), expected {ew}×{eh} "
            f"(shape ({eh}, {ew}, 3), the scene camera's resolution)"
        )
    return Frame(I=I, saturated=saturated, source=kind, path=p)


def _rgb_channels(a: np.ndarray, p: Path) -> np.ndarray:
    """``(H, W, 3)`` from ``(H, W, 3|4)`` (alpha dropped); grey and other layouts raise."""
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (1, 2)):
        raise ValueError(f"{p}: grey image (shape {a.shape}); the estimate needs an RGB frame")
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"{p}: expected an RGB or RGBA image, got array shape {a.shape}")
    return a[..., :3]


def _read_exr_frame(p: Path) -> tuple[np.ndarray, np.ndarray]:

    I = np.ascontiguousarray(_rgb_channels(read_exr(p, dtype=np.float64), p))
    return I, np.zeros(I.shape[:2], bool)


def _png_bit_depth(p: Path) -> int | None:
    """The bit depth in a PNG's IHDR chunk, or ``None`` if the file does not start like a PNG
    (the decoder then says what is wrong)."""
    with open(p, "rb") as fh:
        head = fh.read(26)
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">B", head[24:25])[0]


def _read_srgb8_frame(p: Path) -> tuple[np.ndarray, np.ndarray]:
    import colour
    import imageio.v3 as iio

    if p.suffix.lower() == ".png" and _png_bit_depth(p) == 16:
        raise ValueError(
            f"{p}: 16-bit PNG is not supported (its transfer function is ambiguous); "
            "give linear radiance as EXR or an 8-bit sRGB PNG/JPEG"
        )
    try:
        a = np.asarray(iio.imread(p, plugin="pillow"))
    except Exception as exc:  # Pillow raises OSError, SyntaxError, ValueError, … on bad files
        raise ValueError(
            f"{p}: not a readable {p.suffix.lstrip('.').upper()} image "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    if a.dtype != np.uint8:
        raise ValueError(f"{p}: expected 8-bit code values, got {a.dtype} (shape {a.shape})")
    v = _rgb_channels(a, p)
    saturated = (v >= 255).any(axis=-1)
    I = np.asarray(colour.cctf_decoding(v / 255.0, function="sRGB"), dtype=np.float64)
    return I, saturated
