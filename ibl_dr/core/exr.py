"""OpenEXR images: ``float32`` radiance in, single-part scanline files out, nothing silent.

:func:`read_exr` returns ``(H, W, 3)`` (channels ``R, G, B``), ``(H, W, 4)`` (``R, G, B, A``) or
``(H, W)`` (one channel); HALF and FLOAT are read, anything else is an :class:`ExrError` (a
:class:`ValueError` naming the file). Non-finite and negative values raise by default, or are
repaired or kept on request, with a logged count (the policy and why: docs/CONVENTIONS.md,
"Files"). :func:`write_exr` writes ZIP-compressed FLOAT (or HALF) and refuses non-finite values
and, for HALF, values beyond 65504, rather than writing inf or clipping.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import OpenEXR

from ibl_dr.core.io import atomic_path

log = logging.getLogger(__name__)


#: Largest finite IEEE half-float value.
HALF_MAX = 65504.0


#: How many offending positions an error message lists.
_MAX_POSITIONS = 5


NonfinitePolicy = Literal["raise", "repair"]


NegativePolicy = Literal["raise", "repair", "keep"]


class ExrError(ValueError):
    """An EXR file that cannot be read, or whose pixels break the requested policy."""


@dataclass(frozen=True)
class PixelReport:
    """What :func:`read_exr_with_report` found in an image's values.

    Counts are of values (channel samples), not pixels. ``min``/``max`` are over the finite
    values as stored in the file, before any repair (NaN when there are none).
    """

    n_nan: int
    n_inf: int
    n_negative: int
    repaired: bool
    min: float
    max: float
    channels: tuple[str, ...] = ()


_PIXEL_TYPE_NAMES = {0: "UINT", 1: "HALF", 2: "FLOAT"}


_COMPRESSIONS = {"zip": OpenEXR.ZIP_COMPRESSION, "none": OpenEXR.NO_COMPRESSION}


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _open_exr(path: Path, *, header_only: bool) -> OpenEXR.File:
    """Open an EXR with the modern API, turning every failure into an :class:`ExrError`."""
    if not path.is_file():
        raise ExrError(f"{path}: no such file")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic.startswith(b"\x89PNG") or magic.startswith(b"\xff\xd8"):  # PNG, JPEG
        raise ExrError(
            f"{path}: an 8-bit image (PNG/JPEG), but linear HDR radiance is required here "
            "(OpenEXR; an 8-bit capture clips the sun and the sky)"
        )
    try:
        exr = OpenEXR.File(str(path), separate_channels=True, header_only=header_only)
        n_parts = len(exr.parts)
    except Exception as exc:
        raise ExrError(
            f"{path}: not a readable OpenEXR file ({type(exc).__name__}: {exc})"
        ) from exc
    if n_parts == 0:
        # OpenEXR 3.5 does not raise on a truncated file: it prints a warning and yields no parts.
        raise ExrError(f"{path}: truncated or corrupt OpenEXR file (no readable part)")
    return exr


def _channel_order(names: Sequence[str], path: Path) -> tuple[str, ...]:
    """The channel order of the returned array for the file's channel ``names``."""
    present = set(names)
    if present == {"R", "G", "B"}:
        return ("R", "G", "B")
    if present == {"R", "G", "B", "A"}:
        return ("R", "G", "B", "A")
    if len(present) == 1:
        return (next(iter(present)),)
    raise ExrError(
        f"{path}: unsupported channel set {sorted(present)}; expected R,G,B or R,G,B,A "
        "or a single channel"
    )


def _channel_array(channel: Any, name: str, path: Path) -> np.ndarray:
    """One channel's pixels ``(H, W)`` as stored (float16 or float32, not copied), refusing
    UINT and subsampled channels."""
    if channel.xSampling != 1 or channel.ySampling != 1:
        raise ExrError(
            f"{path}: channel {name!r} is subsampled "
            f"({channel.xSampling}x{channel.ySampling}); not supported"
        )
    pixels = np.asarray(channel.pixels)
    if pixels.dtype not in (np.float16, np.float32):
        raise ExrError(f"{path}: channel {name!r} has pixel dtype {pixels.dtype}; need HALF/FLOAT")
    return pixels


def _rgb_layers(names: Sequence[str]) -> list[str]:
    """The layer prefixes (``""`` or ``"beauty."``) under which ``names`` hold R, G and B."""
    present = set(names)
    prefixes = {
        n[:-1] for n in names if n.endswith(("R", "G", "B")) and (len(n) == 1 or n[-2] == ".")
    }
    return sorted(p for p in prefixes if {p + "R", p + "G", p + "B"} <= present)


def rgb_layer(path: str | os.PathLike[str]) -> tuple[int, str]:
    """``(part index, layer prefix)`` of the RGB image in an EXR: the first part holding R, G, B
    channels — unprefixed, else the first ``<layer>.R/G/B`` in name order (multi-part and
    multi-layer files, e.g. a renderer's ``beauty`` part beside ``depth``). :class:`ExrError`
    listing the parts and channels when there is none."""
    p = Path(path)
    exr = _open_exr(p, header_only=True)
    seen = []
    for i in range(len(exr.parts)):
        names = [ch.name for ch in exr.header(i)["channels"]]
        layers = _rgb_layers(names)
        if layers:
            return i, layers[0]
        seen.append(f"part {i}: {', '.join(sorted(names)) or 'no channels'}")
    raise ExrError(f"{p}: no RGB layer (R, G, B channels) in any part; {'; '.join(seen)}")


def read_exr_rgb_with_report(
    path: str | os.PathLike[str],
    *,
    nonfinite: NonfinitePolicy = "raise",
    negative: NegativePolicy = "raise",
) -> tuple[np.ndarray, PixelReport, str]:
    """The RGB image of an EXR (single- or multi-part, RGB or RGBA, HALF or FLOAT; the part and
    layer :func:`rgb_layer` picks) as float32 ``(H, W, 3)``, its :class:`PixelReport` and where it
    came from (``"part 0"``, ``"part 1 'beauty', layer 'beauty.'"``); policies as
    :func:`read_exr_with_report`."""
    p = Path(path)
    part, prefix = rgb_layer(p)
    exr = _open_exr(p, header_only=False)
    try:
        channels = exr.channels(part)
    except Exception as exc:
        raise ExrError(f"{p}: cannot read channels ({type(exc).__name__}: {exc})") from exc
    order = tuple(prefix + c for c in "RGB")
    image = np.stack([_channel_array(channels[n], n, p) for n in order], axis=-1, dtype=np.float32)
    report = checked_pixels(image, ("R", "G", "B"), p, nonfinite, negative)
    where = f"part {part}" if len(exr.parts) == 1 else f"part {part} {exr.parts[part].name()!r}"
    return image, report, where + (f", layer {prefix!r}" if prefix else "")


def _read_exr_raw(path: Path, dtype=np.float32) -> tuple[np.ndarray, tuple[str, ...]]:
    """Pixels of a single-part EXR as ``dtype`` (H, W[, C]) and their channel names."""
    exr = _open_exr(path, header_only=False)
    if len(exr.parts) != 1:
        raise ExrError(
            f"{path}: multi-part EXR with {len(exr.parts)} parts; only single-part files are "
            "supported"
        )
    try:
        channels = exr.channels(0)
    except Exception as exc:
        raise ExrError(f"{path}: cannot read channels ({type(exc).__name__}: {exc})") from exc
    order = _channel_order(list(channels), path)
    planes = [_channel_array(channels[name], name, path) for name in order]
    if len(planes) == 1:
        return planes[0].astype(dtype), order
    return np.stack(planes, axis=-1, dtype=dtype), order


def _positions(mask: np.ndarray, channels: tuple[str, ...]) -> list[tuple[int, int, str]]:
    """The first few ``(row, col, channel)`` positions where ``mask`` is true."""
    out = []
    for idx in np.argwhere(mask)[:_MAX_POSITIONS]:
        row, col = int(idx[0]), int(idx[1])
        channel = channels[int(idx[2])] if mask.ndim == 3 else channels[0]
        out.append((row, col, channel))
    return out


def _finite_range(image: np.ndarray) -> tuple[float, float]:
    finite = image[np.isfinite(image)]
    if finite.size == 0:
        return float("nan"), float("nan")
    return float(finite.min()), float(finite.max())


def _apply_nonfinite(
    image: np.ndarray, policy: str, channels: tuple[str, ...], path: Path
) -> tuple[int, int]:
    """Check (and with ``"repair"`` zero in place) NaN/inf; return ``(n_nan, n_inf)``."""
    nan = np.isnan(image)
    inf = np.isinf(image)
    n_nan, n_inf = int(nan.sum()), int(inf.sum())
    if n_nan + n_inf == 0:
        return n_nan, n_inf
    bad = nan | inf
    if policy == "raise":
        raise ExrError(
            f"{path}: {n_nan + n_inf} non-finite values ({n_nan} NaN, {n_inf} inf), first at "
            f"(row, col, channel) {_positions(bad, channels)}; pass nonfinite='repair' to set "
            "them to 0"
        )
    image[bad] = 0.0
    log.warning("%s: replaced %d NaN and %d inf values by 0", path, n_nan, n_inf)
    return n_nan, n_inf


def _apply_negative(image: np.ndarray, policy: str, channels: tuple[str, ...], path: Path) -> int:
    """Check (and with ``"repair"`` clamp in place) negative values; return their count."""
    negative = image < 0
    n_negative = int(negative.sum())
    if n_negative == 0 or policy == "keep":
        return n_negative
    if policy == "raise":
        raise ExrError(
            f"{path}: {n_negative} negative values (min {float(image.min()):g}), first at "
            f"(row, col, channel) {_positions(negative, channels)}; lossy (DWA) compression "
            "ringing is the usual cause; pass negative='repair' to clamp them to 0 or "
            "negative='keep'"
        )
    image[negative] = 0.0
    log.warning("%s: clamped %d negative values to 0", path, n_negative)
    return n_negative


def checked_pixels(image: np.ndarray, channels: tuple[str, ...], path: Path, nonfinite: str,
                   negative: str) -> PixelReport:  # fmt: skip
    """Apply the ``nonfinite`` and ``negative`` policies to ``image`` (in place) and report."""
    _check_choice("nonfinite", nonfinite, ("raise", "repair"))
    _check_choice("negative", negative, ("raise", "repair", "keep"))
    if image.size:  # min and max propagate NaN: finite, non-negative ends say all is clean
        lo, hi = float(image.min()), float(image.max())
        if np.isfinite(lo) and np.isfinite(hi) and lo >= 0:
            return PixelReport(0, 0, 0, False, lo, hi, channels)
    lo, hi = _finite_range(image)
    n_nan, n_inf = _apply_nonfinite(image, nonfinite, channels, path)
    n_negative = _apply_negative(image, negative, channels, path)
    repaired = (n_nan + n_inf) > 0 or (n_negative > 0 and negative == "repair")
    return PixelReport(n_nan, n_inf, n_negative, repaired, lo, hi, channels)


def read_exr_with_report(
    path: str | os.PathLike[str],
    *,
    nonfinite: NonfinitePolicy = "raise",
    negative: NegativePolicy = "raise",
    dtype=np.float32,
) -> tuple[np.ndarray, PixelReport]:
    """Read a single-part EXR; return ``(image, report)``.

    ``image`` is ``(H, W, 3)`` (RGB), ``(H, W, 4)`` (RGBA) or ``(H, W)`` (one channel), in the
    file's linear units, as ``dtype`` (float32, or float64 made in the same pass). See the
    module docstring for the ``nonfinite`` and ``negative`` policies; :class:`ExrError` for
    unreadable files and for values a ``"raise"`` policy refuses.
    """
    p = Path(path)
    image, channels = _read_exr_raw(p, dtype)
    return image, checked_pixels(image, channels, p, nonfinite, negative)


def read_exr(
    path: str | os.PathLike[str],
    *,
    nonfinite: NonfinitePolicy = "raise",
    negative: NegativePolicy = "raise",
    dtype=np.float32,
) -> np.ndarray:
    """Read a single-part EXR as ``dtype`` (float32 or float64) ``(H, W, 3)``, ``(H, W, 4)``
    or ``(H, W)``.

    Same as :func:`read_exr_with_report` without the report. With the defaults, a file with any
    NaN/inf or negative value raises :class:`ExrError`; real DWAB-compressed HDRIs need
    ``negative="repair"`` or ``negative="keep"``.
    """
    image, _ = read_exr_with_report(path, nonfinite=nonfinite, negative=negative, dtype=dtype)
    return image


def _pixel_types(path: Path, names: Sequence[str]) -> dict[str, str]:
    """Pixel type per channel of part 0 without decoding pixels, if the bindings allow.

    OpenEXR 3.5's ``File(..., header_only=True)`` gives channels without pixels, and
    ``Channel.type()`` derives the type from the pixel array (it raises there), so the types
    come from the legacy ``InputFile`` header. If that is unavailable, the pixels are read.
    """
    try:
        legacy = OpenEXR.InputFile(str(path))
        try:
            header = legacy.header()["channels"]
            return {name: _PIXEL_TYPE_NAMES[int(header[name].type.v)] for name in names}
        finally:
            legacy.close()
    except Exception:
        exr = _open_exr(path, header_only=False)
        return {name: ch.type().name for name, ch in exr.channels(0).items()}


def exr_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Header facts of an EXR file without decoding its pixels.

    Returns a dict with ``width``, ``height`` (of part 0's data window, pixels), ``channels``
    (part 0's channel names, file order), ``pixel_types`` (name -> ``"HALF"``/``"FLOAT"``/
    ``"UINT"``), ``compression`` (e.g. ``"DWAB_COMPRESSION"``), ``parts`` (number of parts) and
    ``part_names``. Multi-part files are described, not refused. Raises :class:`ExrError` for
    unreadable files.
    """
    p = Path(path)
    exr = _open_exr(p, header_only=True)
    header = exr.header(0)
    (x0, y0), (x1, y1) = (np.asarray(v).tolist() for v in header["dataWindow"])
    names = [ch.name for ch in header["channels"]]
    compression = header.get("compression")
    return {
        "width": int(x1 - x0 + 1),
        "height": int(y1 - y0 + 1),
        "channels": names,
        "pixel_types": _pixel_types(p, names),
        "compression": getattr(compression, "name", str(compression)),
        "parts": len(exr.parts),
        "part_names": [part.name() for part in exr.parts],
    }


def _default_channels(image: np.ndarray) -> tuple[str, ...]:
    if image.ndim == 2:
        return ("Y",)
    if image.ndim == 3 and image.shape[2] == 3:
        return ("R", "G", "B")
    if image.ndim == 3 and image.shape[2] == 4:
        return ("R", "G", "B", "A")
    raise ValueError(f"write_exr: image shape {image.shape} is not (H, W), (H, W, 3) or (H, W, 4)")


def _check_write_image(image: np.ndarray, path: Path, half: bool) -> None:
    """Refuse empty, non-float, non-finite and (for HALF) out-of-range images."""
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"{path}: cannot write an empty image of shape {image.shape}")
    if not np.issubdtype(image.dtype, np.floating):
        raise ValueError(f"{path}: image dtype {image.dtype} is not floating point")
    finite = np.isfinite(image)
    if not finite.all():
        bad = np.argwhere(~finite)[:_MAX_POSITIONS].tolist()
        raise ValueError(
            f"{path}: refusing to write {int((~finite).sum())} non-finite values "
            f"(NaN/inf), first at {bad}"
        )
    peak = float(np.abs(image).max())
    if half and peak > HALF_MAX:
        raise ValueError(
            f"{path}: |value| up to {peak:g} exceeds the half-float max {HALF_MAX:g}; "
            "write with half=False (FLOAT) or rescale"
        )


def write_exr(
    path: str | os.PathLike[str],
    image: np.ndarray,
    *,
    half: bool = False,
    channels: Sequence[str] | None = None,
    compression: str = "zip",
) -> None:
    """Write a float image as a single-part scanline EXR (ZIP-compressed by default),
    atomically.

    Parameters
    ----------
    path:
        Target file; replaced atomically (see :func:`atomic_path`).
    image:
        Floating-point array ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)``, linear radiance.
    half:
        Store HALF (16-bit) channels instead of FLOAT (32-bit). Values with ``|v| > 65504``
        raise instead of becoming inf; small values lose precision as half floats do.
    channels:
        Channel names, one per channel; default ``Y`` / ``R,G,B`` / ``R,G,B,A``.
    compression:
        ``"zip"`` or ``"none"``: noisy float radiance (a camera frame) barely compresses
        (~3 %) and decodes faster stored as it is (at 640×480, 13 against 22 ms a read).

    Raises :class:`ValueError` naming ``path`` for a bad shape or dtype, NaN/inf values, or half
    overflow, and :class:`ExrError` if OpenEXR fails to write.
    """
    p = Path(path)
    arr = np.asarray(image)
    default_names = _default_channels(arr)  # also the shape check
    names = tuple(channels) if channels is not None else default_names
    n_channels = len(default_names)
    if channels is not None:
        if len(names) != n_channels or len(set(names)) != len(names) or not all(names):
            raise ValueError(
                f"{p}: channels {list(names)} must be {n_channels} distinct non-empty names "
                f"for image shape {arr.shape}"
            )
    _check_write_image(arr, p, half)
    _check_choice("compression", compression, tuple(_COMPRESSIONS))
    dtype = np.float16 if half else np.float32
    planes = [arr] if arr.ndim == 2 else [arr[..., i] for i in range(n_channels)]
    # OpenEXR 3.5 ignores numpy strides: a non-contiguous view would be written as garbage.
    pixel_data = {
        name: np.ascontiguousarray(plane, dtype=dtype)
        for name, plane in zip(names, planes, strict=True)
    }
    header = {"compression": _COMPRESSIONS[compression], "type": OpenEXR.scanlineimage}
    with atomic_path(p) as tmp:
        try:
            OpenEXR.File(header, pixel_data).write(str(tmp))
        except Exception as exc:
            raise ExrError(f"{p}: OpenEXR failed to write ({type(exc).__name__}: {exc})") from exc
