"""Display transforms, applied only at output: exposure, tone map, sRGB encoding.

Radiance stays linear everywhere else; nothing here is ever fed back into the pipeline.
Exposure follows Reinhard et al. (2002), "Photographic tone reproduction for digital images":
scale so the log-average luminance maps to ``key`` (0.18), then the global operator
``x (1 + x / white²) / (1 + x)``; the sRGB transfer function is colour-science's
(IEC 61966-2-1).
"""

from __future__ import annotations

import functools

import colour
import numpy as np

from ibl_dr.core.io import write_figure

#: Rec.709 luminance weights (linear RGB → Y).
REC709_Y = np.array([0.2126, 0.7152, 0.0722])


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Relative luminance ``(…)`` of linear Rec.709 RGB ``(…, 3)``."""
    return np.asarray(rgb, dtype=np.float64) @ REC709_Y


def auto_exposure(rgb: np.ndarray, *, key: float = 0.18, mask: np.ndarray | None = None) -> float:
    """Scale factor mapping the log-average luminance (over ``mask``) to ``key``."""
    Y = luminance(rgb)
    if mask is not None:
        Y = Y[mask]
    Y = Y[np.isfinite(Y) & (Y > 0)]
    if Y.size == 0:
        return 1.0
    return float(key / np.exp(np.mean(np.log(Y + 1e-12))))


def to_display(rgb: np.ndarray, *, exposure: float | None = None, white: float = 4.0) -> np.ndarray:
    """Linear radiance ``(H, W, 3)`` → 8-bit sRGB ``(H, W, 3)`` uint8 for viewing (compiled,
    :func:`ibl_dr.core.kernels.display_srgb8`; :func:`to_display_reference` is the same in
    numpy and colour-science, which ``tests/test_io.py`` checks it against)."""
    from ibl_dr.core import kernels  # deferred: numba, off the CLI's --help path

    a = np.asarray(rgb)
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
    k = auto_exposure(np.where(np.isfinite(a), a, 0.0)) if exposure is None else exposure
    out = np.empty(a.shape, np.uint8)
    kernels.display_srgb8(np.ascontiguousarray(a).reshape(-1), float(k), float(white),
                          *srgb8_steps(), out.reshape(-1))  # fmt: skip
    return out


def _srgb8(t: np.ndarray) -> np.ndarray:
    """The 8-bit sRGB codes of ``t`` in [0, 1] (colour-science's encoding, rounded half to
    even): what :func:`to_display_reference` does after the tone curve."""
    return np.round(colour.cctf_encoding(t, function="sRGB") * 255)


@functools.cache
def srgb8_steps(bins: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """The step table of the 8-bit sRGB encoding on [0, 1]: ``tau`` ``(257,)`` float64, the
    least ``t`` whose code (:func:`_srgb8`) is ``k`` (found by bisection to the last bit, so the
    table gives the reference's codes exactly; ``tau[256] = inf``), and ``start`` ``(bins + 1,)``
    uint8, the code of ``j/bins`` (``bins`` a power of two, so ``j/bins ≤ t`` exactly for
    ``j = ⌊t·bins⌋``; fine enough that no bin holds two steps, else a ValueError)."""
    k = np.arange(1, 256, dtype=np.float64)
    lo, hi = np.zeros(255), np.ones(255)  # code(lo) < k ≤ code(hi)
    while True:
        mid = lo + (hi - lo) / 2
        moving = (mid > lo) & (mid < hi)
        if not moving.any():
            break
        up = _srgb8(mid) >= k
        hi = np.where(moving & up, mid, hi)
        lo = np.where(moving & ~up, mid, lo)
    tau = np.concatenate([[0.0], hi, [np.inf]])
    start = _srgb8(np.arange(bins + 1) / bins).astype(np.uint8)
    if bins & (bins - 1) or np.diff(np.floor(hi * bins)).min() < 1:
        raise ValueError(
            f"srgb8_steps: {bins} bins is not a power of two fine enough for one step a bin"
        )
    return tau, start


def to_display_reference(rgb: np.ndarray, *, exposure: float | None = None, white: float = 4.0):
    """:func:`to_display` in numpy, the sRGB encoding colour-science's."""
    a = np.asarray(rgb, dtype=np.float64)
    a = np.where(np.isfinite(a), a, 0.0)
    x = np.maximum(a, 0.0) * (auto_exposure(a) if exposure is None else exposure)
    t = x * (1 + x / white**2) / (1 + x)
    return _srgb8(np.clip(t, 0.0, 1.0)).astype(np.uint8)


def normals_to_display(n: np.ndarray) -> np.ndarray:
    """Unit normals ``(H, W, 3)`` → uint8 image (``(n + 1)/2``; zero vectors black)."""
    n = np.asarray(n, dtype=np.float64)
    valid = np.linalg.norm(n, axis=-1, keepdims=True) > 0.5
    return np.round(np.where(valid, (n + 1) / 2, 0) * 255).astype(np.uint8)


def contact_sheet(path, panels: list[tuple[str, np.ndarray]], title: str, *, cols: int = 3):
    """A PNG grid of labelled images (uint8 RGB, or 2-D float maps shown with viridis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.2 * rows))
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (name, img) in zip(np.ravel(axes), panels, strict=False):
        ax.imshow(img, cmap="viridis" if img.ndim == 2 else None, interpolation="nearest")
        ax.set_title(name, fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    write_figure(path, fig)
