"""Atomic file writes, JSON, PNG and figure output, and portable file names.

Everything that writes a file goes through :func:`atomic_write` / :func:`atomic_path`: the data
lands in a temporary file in the target's directory (``.<name>.<random>.tmp``), is flushed and
fsynced, and replaces the target with :func:`os.replace` only on success. A crash or an exception
leaves the old file as it was and no temporary file behind. EXR images: :mod:`ibl_dr.core.exr`;
meshes: :mod:`ibl_dr.core.mesh_io` (file policies in docs/CONVENTIONS.md, "Files").
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

log = logging.getLogger(__name__)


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


# --------------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------------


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
