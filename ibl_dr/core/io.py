"""File input/output for ibl_dr: atomic writes, OpenEXR images and triangle meshes.

Everything that writes a file goes through :func:`atomic_write` / :func:`atomic_path`: the data
lands in a temporary file in the target's directory (``.<name>.<random>.tmp``), is flushed and
fsynced, and replaces the target with :func:`os.replace` only on success. A crash or an exception
leaves the old file as it was and no temporary file behind.

EXR images
----------
:func:`read_exr` returns ``float32`` arrays, in the file's (linear, scene-referred) radiance units:

* ``(H, W, 3)`` for a file whose channels are exactly ``R, G, B``,
* ``(H, W, 4)`` for ``R, G, B, A``,
* ``(H, W)`` for a file with one channel of any name (``Y``, ``Z``, ...).

HALF and FLOAT channels are read (HALF is widened to float32 exactly); UINT channels, subsampled
channels, other channel sets and multi-part files are refused with :class:`ExrError`, as are
missing, truncated and non-EXR files. :class:`ExrError` is a :class:`ValueError` and its message
always names the file.

Pixel policy. Nothing is changed silently; the caller chooses:

``nonfinite`` (NaN, +inf, -inf), default ``"raise"``
    ``"raise"``: :class:`ExrError` with the count and the first few ``(row, col, channel)``
    positions. ``"repair"``: those values become 0 and a ``logging`` warning gives the count.
    Non-finite radiance is never meaningful, and a NaN spreads through every integral it touches,
    so it must not pass unnoticed.
``negative`` (finite values below 0), default ``"raise"``
    ``"raise"``: :class:`ExrError` with the count, the minimum and the first positions.
    ``"repair"``: clamped to 0, with a logged count. ``"keep"``: left as they are.
    Negative radiance is unphysical, but lossy compression (DWAA/DWAB ringing next to very bright
    pixels such as a clipped sun) produces it in real captures: the HDRIs in
    ``shared/data/hdri`` all have some. Raising by default makes the caller decide, once, whether
    clamping (which adds energy) or keeping (which keeps the file's mean) suits the computation.

The non-finite check runs first; values repaired to 0 are not counted as negative. Counts are
of values (channel samples), not of pixels. :func:`read_exr_with_report` also returns a
:class:`PixelReport` with the counts and the range of the finite values as stored in the file.

:func:`write_exr` writes single-part scanline files with ZIP compression, FLOAT by default or
HALF on request, and refuses non-finite values and (for HALF) values beyond the half maximum
65504 rather than writing inf or clipping.

Meshes
------
:func:`load_mesh` loads GLB/GLTF/OBJ/PLY/STL through trimesh with ``process=False`` (no vertex
merging, no face removal) and concatenates a scene into one :class:`trimesh.Trimesh` with its node
transforms applied. It raises :class:`MeshError` (a :class:`ValueError` naming the file) for a
missing or unreadable file and for a file that yields no usable triangles. Draco-compressed glTF
needs the ``DracoPy`` package; without it trimesh only logs a warning and returns placeholder
geometry (all vertices at the origin, all faces ``[0, 0, 0]``, in trimesh 5.2) or no geometry at
all, which :func:`load_mesh` turns into an error that mentions DracoPy. :func:`mesh_report`
counts degenerate and duplicate faces; :func:`clean_mesh` removes them on request.

This module needs only numpy, OpenEXR and trimesh (never Mitsuba, Dr.Jit or OpenGL).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import secrets
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
import OpenEXR
import trimesh

log = logging.getLogger(__name__)

__all__ = [
    "HALF_MAX",
    "ExrError",
    "MeshError",
    "MeshReport",
    "PixelReport",
    "atomic_path",
    "atomic_write",
    "clean_mesh",
    "exr_info",
    "load_mesh",
    "mesh_report",
    "read_exr",
    "read_exr_with_report",
    "write_bytes_atomic",
    "write_exr",
    "write_json_atomic",
    "write_text_atomic",
]

#: Largest finite IEEE half-float value.
HALF_MAX = 65504.0

#: How many offending positions an error message lists.
_MAX_POSITIONS = 5

NonfinitePolicy = Literal["raise", "repair"]
NegativePolicy = Literal["raise", "repair", "keep"]


class ExrError(ValueError):
    """An EXR file that cannot be read, or whose pixels break the requested policy."""


class MeshError(ValueError):
    """A mesh file that cannot be loaded or that holds no usable triangles."""


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------


def portable_name(label: str) -> str:
    """A label as a portable file or folder name: ASCII letters, digits, ``.-_`` only
    (``"sun moved 15°"`` → ``"sun_moved_15deg"``)."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", label.replace("°", "deg"))


def _create_temp(directory: Path, name: str) -> Path:
    """Create a new empty ``.<name>.<random>.tmp`` in ``directory``.

    Opened with mode 0o666 so the kernel applies the umask, as for a plain ``open(path, "w")``
    (``tempfile.mkstemp`` would give 0o600, and reading the umask means changing it).
    """
    for _ in range(100):
        tmp = directory / f".{name}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"could not create a temporary file for {name!r} in {directory}")


def _fsync_dir(directory: Path) -> None:
    """Best-effort fsync of a directory, so that a rename survives a crash (POSIX only)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    For writers that want a file *name* rather than a file object (e.g. OpenEXR). The temporary
    file (``.<name>.<random>.tmp`` in the target's directory) exists, empty, when the block
    starts. On a normal exit it is fsynced, given the target's permission bits (a new file gets
    the umask default) and moved onto ``path`` with :func:`os.replace`. On an exception it
    is removed and ``path`` is left untouched.
    """
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    tmp = _create_temp(directory, target.name)
    try:
        yield tmp
        _fsync_file(tmp)
        if target.exists():
            os.chmod(tmp, target.stat().st_mode & 0o7777)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    _fsync_dir(directory)


@contextlib.contextmanager
def atomic_write(
    path: str | os.PathLike[str], mode: str = "wb", *, encoding: str = "utf-8"
) -> Iterator[IO[Any]]:
    """Open ``path`` for writing so that it is replaced atomically when the block succeeds.

    Parameters
    ----------
    path:
        Target file. Its directory must exist.
    mode:
        ``"wb"`` (binary, the default) or ``"w"`` (text, with ``encoding``).
    encoding:
        Text encoding for ``mode="w"``; ignored for binary.

    Yields the open temporary file (``.<name>.<random>.tmp`` in the same directory). On success
    it is flushed, fsynced and moved onto ``path`` (:func:`os.replace`); if the block raises,
    the temporary file is removed and an existing ``path`` keeps its old content.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write: mode must be 'wb' or 'w', got {mode!r}")
    kwargs = {} if mode == "wb" else {"encoding": encoding}
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh
        fh.flush()


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)


def write_text_atomic(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`)."""
    with atomic_write(path, "w", encoding=encoding) as fh:
        fh.write(text)


def _json_default(obj: Any) -> Any:
    """JSON fallback for numpy scalars/arrays and paths (NaN still refused by the encoder)."""
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, sort_keys: bool = False) -> None:
    """Write ``obj`` as JSON (indent 2, trailing newline) to ``path`` atomically.

    NaN and ±inf are refused (``allow_nan=False``): a :class:`ValueError` naming ``path`` is
    raised before anything is written. numpy scalars and arrays are converted with ``tolist``.
    """
    try:
        text = json.dumps(
            obj, indent=2, allow_nan=False, sort_keys=sort_keys, default=_json_default
        )
    except ValueError as exc:
        raise ValueError(f"{os.fspath(path)}: refusing to write JSON: {exc}") from exc
    write_text_atomic(path, text + "\n")


# --------------------------------------------------------------------------------------------
# EXR
# --------------------------------------------------------------------------------------------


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
    """One channel's pixels as float32 ``(H, W)``, refusing UINT and subsampled channels."""
    if channel.xSampling != 1 or channel.ySampling != 1:
        raise ExrError(
            f"{path}: channel {name!r} is subsampled "
            f"({channel.xSampling}x{channel.ySampling}); not supported"
        )
    pixels = np.asarray(channel.pixels)
    if pixels.dtype not in (np.float16, np.float32):
        raise ExrError(f"{path}: channel {name!r} has pixel dtype {pixels.dtype}; need HALF/FLOAT")
    return pixels.astype(np.float32)


def _read_exr_raw(path: Path) -> tuple[np.ndarray, tuple[str, ...]]:
    """Pixels of a single-part EXR as float32 (H, W[, C]) and their channel names."""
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
    image = planes[0] if len(planes) == 1 else np.stack(planes, axis=-1)
    return image, order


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


def read_exr_with_report(
    path: str | os.PathLike[str],
    *,
    nonfinite: NonfinitePolicy = "raise",
    negative: NegativePolicy = "raise",
) -> tuple[np.ndarray, PixelReport]:
    """Read a single-part EXR; return ``(image, report)``.

    ``image`` is float32 ``(H, W, 3)`` (RGB), ``(H, W, 4)`` (RGBA) or ``(H, W)`` (one channel),
    in the file's linear units. See the module docstring for the ``nonfinite`` and ``negative``
    policies; :class:`ExrError` for unreadable files and for values a ``"raise"`` policy refuses.
    """
    _check_choice("nonfinite", nonfinite, ("raise", "repair"))
    _check_choice("negative", negative, ("raise", "repair", "keep"))
    p = Path(path)
    image, channels = _read_exr_raw(p)
    lo, hi = _finite_range(image)
    n_nan, n_inf = _apply_nonfinite(image, nonfinite, channels, p)
    n_negative = _apply_negative(image, negative, channels, p)
    repaired = (n_nan + n_inf) > 0 or (n_negative > 0 and negative == "repair")
    report = PixelReport(n_nan, n_inf, n_negative, repaired, lo, hi, channels)
    return image, report


def read_exr(
    path: str | os.PathLike[str],
    *,
    nonfinite: NonfinitePolicy = "raise",
    negative: NegativePolicy = "raise",
) -> np.ndarray:
    """Read a single-part EXR as float32 ``(H, W, 3)``, ``(H, W, 4)`` or ``(H, W)``.

    Same as :func:`read_exr_with_report` without the report. With the defaults, a file with any
    NaN/inf or negative value raises :class:`ExrError`; real DWAB-compressed HDRIs need
    ``negative="repair"`` or ``negative="keep"``.
    """
    image, _ = read_exr_with_report(path, nonfinite=nonfinite, negative=negative)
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
) -> None:
    """Write a float image as a single-part, ZIP-compressed scanline EXR, atomically.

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
    dtype = np.float16 if half else np.float32
    planes = [arr] if arr.ndim == 2 else [arr[..., i] for i in range(n_channels)]
    # OpenEXR 3.5 ignores numpy strides: a non-contiguous view would be written as garbage.
    pixel_data = {
        name: np.ascontiguousarray(plane, dtype=dtype)
        for name, plane in zip(names, planes, strict=True)
    }
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(p) as tmp:
        try:
            OpenEXR.File(header, pixel_data).write(str(tmp))
        except Exception as exc:
            raise ExrError(f"{p}: OpenEXR failed to write ({type(exc).__name__}: {exc})") from exc


# --------------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------------

MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl")

#: A face is degenerate when twice its area is at most this times its longest edge squared
#: (i.e. its height is below 1e-12 of its longest edge), or when it repeats a vertex index.
_DEGENERATE_RTOL = 1e-12


@dataclass(frozen=True)
class MeshReport:
    """Facts about a triangle mesh, as loaded (nothing merged or removed).

    ``n_degenerate``: faces of zero area (repeated vertex index, or height below 1e-12 of the
    longest edge). ``n_duplicate``: further copies of a non-degenerate face with the same three
    vertex *positions* in any order (the first copy is not counted), so
    ``n_degenerate + n_duplicate`` is what :func:`clean_mesh` removes. ``bounds``:
    ``((xmin, ymin, zmin), (xmax, ymax, zmax))`` in the file's units, ``None`` without vertices.
    """

    n_vertices: int
    n_faces: int
    n_degenerate: int
    n_duplicate: int
    watertight: bool
    winding_consistent: bool
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None


def _degenerate_mask(mesh: trimesh.Trimesh) -> np.ndarray:
    """Boolean ``(F,)``: faces with a repeated index or (numerically) zero area."""
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros(0, dtype=bool)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
    repeated |= faces[:, 0] == faces[:, 2]
    tri = np.asarray(mesh.vertices, dtype=np.float64)[faces]
    e01, e02, e12 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], tri[:, 2] - tri[:, 1]
    double_area = np.linalg.norm(np.cross(e01, e02), axis=1)
    longest_sq = np.max([np.einsum("ij,ij->i", e, e) for e in (e01, e02, e12)], axis=0)
    return repeated | (double_area <= _DEGENERATE_RTOL * longest_sq)


def _duplicate_mask(mesh: trimesh.Trimesh, candidates: np.ndarray) -> np.ndarray:
    """Boolean ``(F,)``: among ``candidates`` faces, every repeat after a face's first copy."""
    faces = np.asarray(mesh.faces, dtype=np.int64)
    dup = np.zeros(len(faces), dtype=bool)
    index = np.flatnonzero(candidates)
    if index.size == 0:
        return dup
    _, position_id = np.unique(np.asarray(mesh.vertices), axis=0, return_inverse=True)
    keys = np.sort(position_id.reshape(-1)[faces[index]], axis=1)
    _, first = np.unique(keys, axis=0, return_index=True)
    is_repeat = np.ones(index.size, dtype=bool)
    is_repeat[first] = False
    dup[index[is_repeat]] = True
    return dup


def _bounds(mesh: trimesh.Trimesh) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    if len(mesh.vertices) == 0:
        return None
    lo, hi = np.asarray(mesh.vertices).min(axis=0), np.asarray(mesh.vertices).max(axis=0)
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)


def mesh_report(mesh: trimesh.Trimesh) -> MeshReport:
    """Count vertices, faces, degenerate and duplicate faces; watertightness; winding; bounds.

    Reads ``mesh`` only. Watertightness and winding are trimesh's (on the faces as they are, so
    unmerged seam vertices make a mesh non-watertight).
    """
    degenerate = _degenerate_mask(mesh)
    duplicate = _duplicate_mask(mesh, ~degenerate)
    has_faces = len(mesh.faces) > 0
    return MeshReport(
        n_vertices=len(mesh.vertices),
        n_faces=len(mesh.faces),
        n_degenerate=int(degenerate.sum()),
        n_duplicate=int(duplicate.sum()),
        watertight=bool(mesh.is_watertight) if has_faces else False,
        winding_consistent=bool(mesh.is_winding_consistent) if has_faces else False,
        bounds=_bounds(mesh),
    )


def clean_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict[str, int]]:
    """Remove degenerate faces, duplicate faces and unreferenced vertices.

    Returns a cleaned copy (``mesh`` is not modified) and the counts removed, with keys
    ``"degenerate_faces"``, ``"duplicate_faces"`` and ``"unreferenced_vertices"``. The first
    copy of each duplicate face is kept. Vertices are not merged. Counts are logged (INFO).
    """
    degenerate = _degenerate_mask(mesh)
    duplicate = _duplicate_mask(mesh, ~degenerate)
    cleaned = mesh.copy()
    cleaned.update_faces(~(degenerate | duplicate))
    n_before = len(cleaned.vertices)
    cleaned.remove_unreferenced_vertices()
    removed = {
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(duplicate.sum()),
        "unreferenced_vertices": n_before - len(cleaned.vertices),
    }
    if any(removed.values()):
        log.info(
            "clean_mesh: removed %(degenerate_faces)d degenerate faces, %(duplicate_faces)d "
            "duplicate faces, %(unreferenced_vertices)d unreferenced vertices",
            removed,
        )
    return cleaned, removed


def _gltf_uses_draco(path: Path) -> bool | None:
    """Whether a .glb/.gltf declares KHR_draco_mesh_compression; ``None`` if unknown."""
    try:
        if path.suffix.lower() == ".gltf":
            doc = json.loads(path.read_text(encoding="utf-8"))
        else:
            with open(path, "rb") as fh:
                magic, _, _, chunk_len, chunk_type = struct.unpack("<4sIII4s", fh.read(20))
                if magic != b"glTF" or chunk_type != b"JSON":
                    return None
                doc = json.loads(fh.read(chunk_len))
    except (OSError, ValueError, struct.error):
        return None
    used = set(doc.get("extensionsUsed", [])) | set(doc.get("extensionsRequired", []))
    return "KHR_draco_mesh_compression" in used


def _dracopy_importable() -> bool:
    try:
        import DracoPy  # noqa: F401
    except ImportError:
        return False
    return True


def _draco_hint(path: Path) -> str:
    """Extra explanation about DracoPy for glTF files ('' for other formats)."""
    if path.suffix.lower() not in (".glb", ".gltf"):
        return ""
    uses = _gltf_uses_draco(path)
    have = _dracopy_importable()
    state = "DracoPy is installed" if have else "DracoPy is NOT importable"
    if uses:
        what = "the file is Draco-compressed (KHR_draco_mesh_compression)"
    elif uses is None:
        what = "the file may be Draco-compressed"
    else:
        return "; the file declares no Draco compression, so a missing DracoPy is not the cause"
    return (
        f"; {what} and {state} — without DracoPy, trimesh decodes Draco meshes to empty or "
        "all-zero placeholder geometry with only a log warning (pip install DracoPy)"
    )


def _as_trimesh(loaded: Any, path: Path) -> trimesh.Trimesh:
    """What trimesh.load returned, as one Trimesh (scene concatenated with transforms)."""
    if isinstance(loaded, trimesh.Scene):
        if len(loaded.geometry) == 0:
            raise MeshError(f"{path}: the file contains no geometry{_draco_hint(path)}")
        loaded = (
            loaded.to_geometry()
            if hasattr(loaded, "to_geometry")
            else loaded.dump(concatenate=True)
        )
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: not a triangle mesh (trimesh gave {type(loaded).__name__})")
    return loaded


def _check_geometry(mesh: trimesh.Trimesh, path: Path) -> None:
    """Refuse meshes without vertices/faces, with non-finite vertices, or all-degenerate."""
    n_v, n_f = len(mesh.vertices), len(mesh.faces)
    if n_v == 0 or n_f == 0:
        raise MeshError(f"{path}: decoded to {n_v} vertices and {n_f} faces{_draco_hint(path)}")
    if not np.isfinite(np.asarray(mesh.vertices)).all():
        raise MeshError(f"{path}: vertex positions contain NaN/inf")
    if _degenerate_mask(mesh).all():
        raise MeshError(
            f"{path}: all {n_f} faces are degenerate (zero area; e.g. placeholder geometry with "
            f"every vertex at one point){_draco_hint(path)}"
        )


def load_mesh(path: str | os.PathLike[str]) -> trimesh.Trimesh:
    """Load a GLB/GLTF/OBJ/PLY/STL file as one triangle mesh, unprocessed.

    Loaded with ``process=False``: vertices are not merged and no face is dropped (inspect with
    :func:`mesh_report`, remove with :func:`clean_mesh`). A scene's meshes are concatenated into
    one :class:`trimesh.Trimesh` with their node transforms applied; positions in the file's
    units (glTF: metres). Vertices ``(N, 3)`` float64, faces ``(F, 3)`` int64.

    Raises :class:`MeshError` naming the file if it is missing, has an unsupported suffix, fails
    to load, or yields no vertices, no faces, non-finite vertices or only degenerate faces (the
    message mentions DracoPy for .glb/.gltf).
    """
    p = Path(path)
    if not p.is_file():
        raise MeshError(f"{p}: no such file")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{p}: unsupported mesh format {p.suffix!r}; expected {MESH_SUFFIXES}")
    try:
        loaded = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:
        raise MeshError(f"{p}: trimesh failed to load it ({type(exc).__name__}: {exc})") from exc
    mesh = _as_trimesh(loaded, p)
    _check_geometry(mesh, p)
    return mesh


def json_safe(v):
    """``v`` with numpy scalars/arrays turned into Python ones and non-finite floats into
    ``None`` (strict JSON: NaN never lands in a file silently)."""
    if isinstance(v, np.ndarray):
        return [json_safe(x) for x in v.tolist()]
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    return v


def write_png(path: str | os.PathLike[str], img: np.ndarray) -> None:
    """Write an 8-bit image ``(H, W)`` / ``(H, W, 3|4)`` uint8 as PNG, atomically."""
    import io as _io

    import imageio.v3 as iio

    a = np.asarray(img)
    if a.dtype != np.uint8:
        raise ValueError(f"{path}: write_png needs uint8 pixels, got {a.dtype}")
    buf = _io.BytesIO()
    iio.imwrite(buf, a, extension=".png")
    write_bytes_atomic(path, buf.getvalue())


def write_figure(path: str | os.PathLike[str], fig, *, dpi: int = 90) -> None:
    """Save a matplotlib figure as PNG, atomically, and close it."""
    import io as _io

    import matplotlib.pyplot as plt

    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
