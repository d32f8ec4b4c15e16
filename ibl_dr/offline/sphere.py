"""Texel geometry and statistics on the sphere of an equirect map: angles from a direction
(spherical caps and rings, free of the ``u = 0/1`` seam and the poles), solid-angle-weighted
quantiles and ring medians, and a Gaussian blur on the sphere.

Maps are ``(H, W)`` or ``(H, W, 3)`` in the equirect layout of :mod:`ibl_dr.core.conventions`
(rows 0 and H − 1 on the poles, ``W = 2H``); angles in radians, solid angles in sr."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ibl_dr.core.conventions import pixel_directions, pixel_solid_angles


@dataclass(frozen=True)
class TexelGrid:
    """Texel geometry of an (H, W) map: ``d`` (H, W, 3), ``dO`` (H, W) sr, ``texel`` rad."""

    H: int
    W: int
    d: np.ndarray
    dO: np.ndarray
    texel: float

    @classmethod
    def of(cls, H: int, W: int) -> TexelGrid:
        return cls(H, W, pixel_directions(H, W), pixel_solid_angles(H, W), math.pi / (H - 1))

    def angle(self, c: np.ndarray) -> np.ndarray:
        """Angle (rad) of every texel from unit direction ``c``, (H, W)."""
        return np.arccos(np.clip(self.d @ c, -1.0, 1.0))


def weighted_quantile(v: np.ndarray, w: np.ndarray, q: float) -> float:
    """Weighted ``q``-quantile of values ``v`` (N,) with weights ``w`` (N,) ≥ 0."""
    if v.size == 0:
        return float("nan")
    order = np.argsort(v, kind="stable")
    cw = np.cumsum(w[order])
    k = int(np.searchsorted(cw, q * cw[-1]))
    return float(v[order][min(k, v.size - 1)])


def ring_median(
    L: np.ndarray, g: TexelGrid, ang: np.ndarray, r0: float, r1: float, sky_only: bool
) -> np.ndarray:
    """Per-channel ΔΩ-weighted median of ``L`` (H, W, 3) over ``r0 ≤ ang < r1`` → (3,).

    ``sky_only``: use the ring's texels above the horizon when there are ≥ 8 of them (the sky
    behind a low sun, not the ground under it)."""
    m = (ang >= r0) & (ang < r1)
    if sky_only and np.count_nonzero(m & (g.d[..., 1] > 0)) >= 8:
        m &= g.d[..., 1] > 0
    if not m.any():
        return np.zeros(3)
    w = g.dO[m]
    return np.array([weighted_quantile(L[m, c], w, 0.5) for c in range(3)])


def unit_or_none(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 and np.isfinite(n) else None


def smooth_sphere(Y: np.ndarray, g: TexelGrid, sigma_deg: float) -> np.ndarray:
    """Approximate Gaussian blur of an (H, W) map on the sphere (σ in degrees): per row along
    the longitude with σ/sin θ (wrapping the seam), then along the latitude."""
    sigma = math.radians(sigma_deg)
    theta = np.arange(g.H) * g.texel
    col = 2.0 * math.pi / g.W
    out = np.empty_like(Y)
    for i in range(g.H):
        s = math.sin(theta[i])
        sc = sigma / (col * s) if s > 1e-9 else np.inf
        if sc > g.W:
            out[i] = Y[i].mean()
        else:
            out[i] = gaussian_filter1d(Y[i], sc, mode="wrap")
    return gaussian_filter1d(out, sigma / g.texel, axis=0, mode="nearest")
