"""The sky of a capture: Pa, the sky's shape, and the sky the capture point cannot see.

A capture at one point sees the sky only where the real scene does not block it; points higher
up or elsewhere see sky that was hidden from the camera (low sky over the rooftops). We complete
it with a clear-sky model fitted to the visible sky texels — Mitsuba's Hosek–Wilkie ``sunsky``
(Hosek & Wilkie 2012) with the sun turned off, the sun direction from the solar model, and the
turbidity and a scale fitted by least squares in log space — and keep the captured texels where
the sky was seen.

All maps are ``(H, W, 3)`` linear radiance in our equirect layout (docs/CONVENTIONS.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr import reference as R
from ibl_dr.conventions import pixel_directions, pixel_solid_angles

TURBIDITIES = (1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0)


@dataclass(frozen=True)
class SkyFit:
    """``turbidity``, ``scale`` of the fitted model, ``log_rms`` its RMS error (natural log of
    radiance, per channel averaged) on the fitted texels, ``n_texels`` used, and ``model``
    ``(H, W, 3)`` the fitted sky (zero below the horizon)."""

    turbidity: float
    scale: np.ndarray
    log_rms: float
    n_texels: int
    model: np.ndarray


def sunsky_sky_map(
    sun_direction, height: int, width: int, *, turbidity: float, ground_albedo: float = 0.2
) -> np.ndarray:
    """Mitsuba ``sunsky`` sky radiance (sun off) at our texel directions, ``(H, W, 3)``."""
    import drjit as dr

    from ibl_dr import mitsuba_scene as MS

    mi = R.mi()
    em = MS.sunsky_dict(
        sun_direction, turbidity=turbidity, ground_albedo=ground_albedo, sun_scale=0.0
    )
    scene = mi.load_dict({"type": "scene", "sky": em})
    d = pixel_directions(height, width).reshape(-1, 3)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = R.vector3f(-d)
    out = R.to_numpy(scene.environment().eval(si)).astype(np.float64)
    return out.reshape(height, width, 3)


def fit_sky(
    L: np.ndarray,
    sky: np.ndarray,
    sun_direction,
    *,
    exclude_sun_deg: float = 8.0,
    turbidities=TURBIDITIES,
) -> SkyFit:
    """Fit the clear-sky model to the capture's visible sky texels (``sky`` mask, above the
    horizon, farther than ``exclude_sun_deg`` from the sun so the sun and its aureole's
    saturation do not steer it)."""
    H, W, _ = L.shape
    d = pixel_directions(H, W)
    l = np.asarray(sun_direction, dtype=np.float64)
    use = sky & (d[..., 1] > 0.02) & (d @ l < np.cos(np.radians(exclude_sun_deg)))
    use &= np.all(L > 0, axis=-1)
    if use.sum() < 50:
        raise ValueError(f"fit_sky: only {int(use.sum())} usable sky texels (need ≥ 50)")
    logL = np.log(L[use])
    best = None
    for T in turbidities:
        M = sunsky_sky_map(l, H, W, turbidity=T)
        ok = np.all(M[use] > 0, axis=-1)
        logM = np.log(M[use][ok])
        k = np.mean(logL[ok] - logM, axis=0)  # per-channel log-scale (LS in log space)
        rms = float(np.sqrt(np.mean((logL[ok] - logM - k) ** 2)))
        if best is None or rms < best[0]:
            best = (rms, T, np.exp(k), M)
    rms, T, scale, M = best
    model = np.where(d[..., 1:2] > 0, M * scale, 0.0)
    return SkyFit(turbidity=T, scale=scale, log_rms=rms, n_texels=int(use.sum()), model=model)


def complete_sky(L: np.ndarray, sky: np.ndarray, fit: SkyFit) -> np.ndarray:
    """The capture's sky texels (sun included) where it saw sky; the fitted model above the
    horizon where the scene hid it; zero below the horizon where the scene hid it."""
    return np.where(sky[..., None], np.maximum(L, 0.0), fit.model)


def horizontal_sky_irradiance(
    L_sky: np.ndarray, *, exclude: np.ndarray | None = None
) -> np.ndarray:
    """Irradiance (RGB) of a sky map on an unoccluded horizontal surface — ``Pa`` when the sun
    is excluded (``exclude`` mask of texels left out, e.g. the sun region)."""
    H, W, _ = L_sky.shape
    d = pixel_directions(H, W)
    w = np.maximum(d[..., 1], 0.0) * pixel_solid_angles(H, W)
    if exclude is not None:
        w = np.where(exclude, 0.0, w)
    return np.einsum("hwc,hw->c", L_sky, w)
