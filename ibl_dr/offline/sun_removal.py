"""Take the sun out of an equirect capture: the cap :func:`ibl_dr.offline.capture_sun.detect_sun`
measured, filled with a smooth surface fitted to the sky around it (the sky without its sun, for
``Pa`` and the sky's shape in Jensen, Andersen & Madsen 2006's model).

Maps are ``(H, W, 3)`` linear radiance in the equirect layout of :mod:`ibl_dr.core.conventions`;
the fill inherits the capture's unit."""

from __future__ import annotations

import math

import numpy as np

from ibl_dr.core.envmap import check_radiance
from ibl_dr.offline.capture_sun import SunDetection
from ibl_dr.offline.sphere import TexelGrid, unit_or_none

__all__ = ["remove_sun"]


def remove_sun(L: np.ndarray, detection: SunDetection, *, name: str = "L") -> np.ndarray:
    """The sky without the sun, ``(H, W, 3)`` float32: ``L`` with the detection's region (the
    cap of radius ``region_radius_deg`` around ``direction``) replaced by a smooth surface
    fitted to the ring ``[R + 1 texel, 2R + 2 texels]`` around it — per channel, weighted least
    squares (weights ΔΩ) of a quadratic in the cap's tangent-plane coordinates (a plane, or the
    ring's median, when the ring has few texels), with 3-MAD outliers dropped twice — clamped to
    the ring's range, so never negative or NaN. Texels outside the region are returned unchanged;
    without a visible sun the result is a copy of ``L``.

    Raises ``ValueError`` when ``L``'s shape differs from the detected map's."""
    L = check_radiance(L, name=name)
    H, W, _ = L.shape
    if detection.shape is not None and tuple(detection.shape) != (H, W):
        raise ValueError(
            f"{name}: shape {(H, W)} differs from the detection's map {tuple(detection.shape)}"
        )
    out = L.astype(np.float32)
    if not detection.sun_visible or detection.direction is None:
        return out
    g = TexelGrid.of(H, W)
    c = np.asarray(detection.direction, dtype=np.float64)
    ang = g.angle(c)
    R = math.radians(detection.region_radius_deg)
    region = ang <= R
    ring = (ang >= R + g.texel) & (ang < 2 * R + 2 * g.texel)
    if ring.sum() < 6:
        ring = ~region
    t1 = unit_or_none(
        np.cross(c, [0.0, 1.0, 0.0]) if abs(c[1]) < 0.9 else np.cross(c, [1.0, 0.0, 0.0])
    )
    t2 = np.cross(c, t1)
    X = _design(g.d[ring] @ t1, g.d[ring] @ t2, int(ring.sum()))
    Xr = _design(g.d[region] @ t1, g.d[region] @ t2, int(ring.sum()))
    w = np.sqrt(g.dO[ring])
    for ch in range(3):
        y = np.maximum(L[ring, ch], 0.0)
        out[region, ch] = _robust_fill(X, y, w, Xr).astype(np.float32)
    return out


def _design(x: np.ndarray, y: np.ndarray, n_fit: int) -> np.ndarray:
    """Polynomial features of tangent-plane coordinates: quadratic with ≥ 30 fitting texels,
    a plane with ≥ 6, else a constant."""
    cols = [np.ones_like(x)]
    if n_fit >= 6:
        cols += [x, y]
    if n_fit >= 30:
        cols += [x * x, x * y, y * y]
    return np.stack(cols, axis=1)


def _robust_fill(X: np.ndarray, y: np.ndarray, w: np.ndarray, Xr: np.ndarray) -> np.ndarray:
    """Weighted least-squares fit of ``y ≈ X β`` dropping 3-MAD outliers (twice), evaluated at
    ``Xr`` and clamped to ``[min y, max y]``; zeros when there is nothing to fit."""
    if y.size == 0:
        return np.zeros(Xr.shape[0])
    keep = np.ones(y.size, dtype=bool)
    beta = np.zeros(X.shape[1])
    beta[0] = float(np.median(y))
    for _ in range(3):
        if keep.sum() < X.shape[1]:
            break
        beta, *_ = np.linalg.lstsq(X[keep] * w[keep, None], y[keep] * w[keep], rcond=None)
        res = np.abs(y - X @ beta)
        keep = res <= 3.0 * 1.4826 * float(np.median(res[keep])) + 1e-12 * float(y.max())
    fill = Xr @ beta
    fill = np.where(np.isfinite(fill), fill, float(np.median(y)))
    return np.clip(fill, float(y.min()), float(y.max()))
