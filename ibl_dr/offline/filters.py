"""Edge-aware smoothing of env-map quantities within each surface of the real scene."""

from __future__ import annotations

import numpy as np


class EdgeAwareFilter:
    """Edge-aware box filter of per-texel irradiance estimates ``(H, W, 3)``.

    Irradiance is smooth across a surface except at shadow edges, while the albedo carries the
    texture, so averaging over the ``(2r+1)²`` neighbours that show the same surface, face the
    same way (n·n' > 0.98), lie at a similar distance (±10 %) and have the same sun visibility
    (|Δs| < 0.05) removes Monte Carlo noise without blurring ρ. The window wraps around in
    longitude; texels outside ``mask`` neither give nor receive. The neighbour masks depend only
    on the guide (``surface_id``, ``normal``, ``distance``, ``s``), so they are built once and
    the filter is applied to as many estimates as needed."""

    def __init__(self, *, surface_id, normal, distance, s=None, mask, radius: int = 3):
        H, W = surface_id.shape
        sid = np.where(mask, surface_id, -2)
        distance = np.where(np.isfinite(distance), distance, 0.0)
        self.taps = []  # (rows, dj, ok (H, W))
        cnt = np.zeros((H, W))
        for di in range(-radius, radius + 1):
            rows = np.clip(np.arange(H) + di, 0, H - 1)
            for dj in range(-radius, radius + 1):
                ok = np.roll(sid[rows], -dj, axis=1) == sid
                ok &= np.sum(np.roll(normal[rows], -dj, axis=1) * normal, axis=-1) > 0.98
                dn = np.roll(distance[rows], -dj, axis=1)
                ok &= np.abs(dn - distance) < 0.1 * np.maximum(distance, 1e-6)
                if s is not None:
                    ok &= np.abs(np.roll(s[rows], -dj, axis=1) - s) < 0.05
                ok &= mask
                self.taps.append((rows, dj, ok))
                cnt += ok
        self.cnt = cnt

    @classmethod
    def for_gbuffer(cls, g, *, s=None, mask=None, radius: int = 3):
        """The filter guided by a G-buffer (:class:`ibl_dr.offline.transport.GBuffer`); ``mask``
        defaults to its non-sky texels."""
        return cls(
            surface_id=g.surface_id,
            normal=g.normal,
            distance=g.distance,
            s=s,
            mask=~g.sky if mask is None else mask,
            radius=radius,
        )

    def __call__(self, E: np.ndarray) -> np.ndarray:
        acc = np.zeros_like(E)
        for rows, dj, ok in self.taps:
            acc += np.where(ok[..., None], np.roll(E[rows], -dj, axis=1), 0.0)
        return np.where(self.cnt[..., None] > 0, acc / np.maximum(self.cnt, 1)[..., None], E)
