"""The sky of a capture: Pa, the sky's shape, and the sky the capture point cannot see.

A capture at one point sees the sky only where the real scene does not block it; points higher
up or elsewhere see sky that was hidden from the camera (low sky over the rooftops). We complete
it with a clear-sky model fitted to the visible sky texels — Mitsuba's Hosek–Wilkie ``sunsky``
(Hosek & Wilkie 2012) with the sun turned off, the sun direction from the solar model, and the
turbidity and a scale fitted by least squares in log space — corrected per elevation by the
median ratio of the seen sky to the model at that elevation (real skies brighten toward the
horizon more than the model does), and keep the captured texels where the sky was seen. The
completion's choice and its measured error on three real skies: docs/SKIES.md.

All maps are ``(H, W, 3)`` linear radiance in our equirect layout (docs/CONVENTIONS.md).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.conventions import pixel_directions, pixel_solid_angles
from ibl_dr.core.envmap import rotate_azimuth
from ibl_dr.core.exr import read_exr
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.folder import OfflineReport

TURBIDITIES = (1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0)


@dataclass(frozen=True)
class SkyFit:
    """``turbidity``, ``scale`` of the fitted model, ``log_rms`` its RMS error (natural log of
    radiance, per channel averaged) on the fitted texels, ``n_texels`` used, and ``model``
    ``(H, W, 3)`` the fitted sky (zero below the horizon); ``completion`` ``(H, W, 3)`` the
    model corrected per elevation (``band_log_ratio`` ``(H, 3)``, the median log ratio of the
    seen sky to the model in each row, interpolated across rows without seen sky) and
    ``completion_log_rms`` its RMS log error on the seen texels away from the scene's edges:
    what fills the sky the capture did not see."""

    turbidity: float
    scale: np.ndarray
    log_rms: float
    n_texels: int
    model: np.ndarray
    completion: np.ndarray | None = None
    band_log_ratio: np.ndarray | None = None
    completion_log_rms: float | None = None


def sunsky_sky_map(
    sun_direction, height: int, width: int, *, turbidity: float, ground_albedo: float = 0.2
) -> np.ndarray:
    """Mitsuba ``sunsky`` sky radiance (sun off) at our texel directions, ``(H, W, 3)``."""
    import drjit as dr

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
    band, completion, c_rms = _band_correction(L, _interior(use), model, d[..., 1] > 0)
    return SkyFit(turbidity=T, scale=scale, log_rms=rms, n_texels=int(use.sum()), model=model,
                  completion=completion, band_log_ratio=band,
                  completion_log_rms=c_rms)  # fmt: skip


def _interior(mask: np.ndarray) -> np.ndarray:
    """``mask`` without the texels next to a texel outside it (rows clamped, columns wrapped):
    a sky texel beside a building mixes the two in the capture."""
    H = mask.shape[0]
    out = mask.copy()
    for di in (-1, 0, 1):
        rows = mask[np.clip(np.arange(H) + di, 0, H - 1)]
        for dj in (-1, 0, 1):
            out &= np.roll(rows, dj, axis=1)
    return out


def _band_correction(L, use, model, up, *, min_texels: int = 3):
    """``(band (H, 3), model·e^band, RMS log error)``: the median log ratio of ``L`` to
    ``model`` over the ``use`` texels of each row (rows with fewer than ``min_texels`` take the
    linear interpolation of their neighbours'; none at all: 0), applied above the horizon."""
    H = L.shape[0]
    band = np.full((H, 3), np.nan)
    ok = use & np.all(model > 0, axis=-1)
    for i in np.flatnonzero(ok.sum(axis=1) >= min_texels):
        m = ok[i]
        band[i] = np.median(np.log(L[i][m] / model[i][m]), axis=0)
    have = np.all(np.isfinite(band), axis=1)
    rows = np.arange(H)
    if have.any():
        band = np.stack([np.interp(rows, rows[have], band[have, c]) for c in range(3)], axis=1)
    else:
        band = np.zeros((H, 3))
    completion = np.where(up[..., None], model * np.exp(band)[:, None, :], 0.0)
    err = np.log(L[ok] / completion[ok]) if ok.any() else np.zeros((1, 3))
    return band, completion, float(np.sqrt(np.mean(err**2)))


def complete_sky(L: np.ndarray, sky: np.ndarray, fit: SkyFit) -> np.ndarray:
    """The capture's sky texels (sun included) where it saw sky; the fit's completion (the
    model corrected per elevation) above the horizon where the scene hid it; zero below the
    horizon where the scene hid it."""
    fill = fit.model if fit.completion is None else fit.completion
    return np.where(sky[..., None], np.maximum(L, 0.0), fill)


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


# --------------------------------------------------------------------------- the sky for any sun

#: How the measured sky is carried from the capture's sun to another (:class:`SkyShapeSource`).
CARRY_METHODS = ("ratio", "ratio-fixed", "capture", "model")


def _box_down(L: np.ndarray, height: int) -> np.ndarray:
    """``L`` ``(H, W, C)`` box-averaged to ``height`` rows (``H/height`` an integer)."""
    H, W = L.shape[:2]
    if height == H:
        return L
    f = H // height
    if f < 1 or H % height or W % f:
        raise ValueError(f"sky map of {H} rows cannot be reduced to {height}")
    return L.reshape(H // f, f, W // f, f, *L.shape[2:]).mean(axis=(1, 3))


def _azimuth_deg(d) -> float:
    d = np.asarray(d, dtype=np.float64)
    return float(np.degrees(np.arctan2(d[0], -d[2])))


@dataclass(frozen=True)
class SkyShapeSource:
    """The sky's radiance for any sun direction, from the sky the capture measured.

    ``L_measured`` ``(H, W, 3)``: the capture's sky with its sun taken out, completed by the
    fitted model where the scene hid it (``sky_completed.exr``), for the sun ``l_capture``;
    ``turbidity``, ``scale`` ``(3,)``: the Hosek–Wilkie fit (:class:`SkyFit`); ``log_rms``:
    the RMS log error of the completion on the seen sky (``SkyFit.completion_log_rms``, the
    typical error of what fills the hidden sky); ``seen_fraction``: the share of the sky's
    horizontal irradiance the capture saw.

    At the capture's sun the sky is the measurement itself (the paper's weighted-ambient map
    comes from the capture). For another sun ``l`` (``method``):

    * ``"ratio"`` (default): the measured sky relative to the fitted model at the capture's sun,
      ``ρ = L_measured / M(l_capture)``, turned about the zenith by the sun's change of azimuth
      (what lies around the sun stays around it), times the model at ``l``:
      ``L(ω; l) = ρ(R⁻¹ω) · M(ω; l)``. With a perfect fit it is the model.
    * ``"ratio-fixed"``: the same with ``ρ`` left in place (clouds stay where they were).
    * ``"capture"``: the measured sky unchanged (no carrying).
    * ``"model"``: the fitted model alone (``M(ω; l)``, the sky the capture is fitted to).

    ``M`` includes the fit's per-channel scale. Chosen by measurement: docs/SKIES.md."""

    L_measured: np.ndarray
    l_capture: np.ndarray
    turbidity: float
    scale: np.ndarray
    log_rms: float
    seen_fraction: float
    method: str = "ratio"

    def __post_init__(self):
        if self.method not in CARRY_METHODS:
            raise ValueError(
                f"sky carry method must be one of {CARRY_METHODS}, got {self.method!r}"
            )

    @functools.cached_property
    def _ratio(self) -> np.ndarray:
        M = self._model(self.l_capture, self.L_measured.shape[0])
        return np.where(M > 0, self.L_measured / np.where(M > 0, M, 1.0), 0.0)

    def _model(self, l, height: int) -> np.ndarray:
        M = sunsky_sky_map(l, height, 2 * height, turbidity=self.turbidity)
        d = pixel_directions(height, 2 * height)
        return np.where(d[..., 1:2] > 0, M * np.asarray(self.scale), 0.0)

    def moved_deg(self, l) -> float:
        """Angle (degrees) between ``l`` and the capture's sun."""
        l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
        return float(np.degrees(np.arccos(np.clip(l @ self.l_capture, -1.0, 1.0))))

    def radiance(self, l, *, method: str | None = None) -> np.ndarray:
        """The sky ``(H, W, 3)`` (capture's unit, zero below the horizon) for the sun ``l``."""
        method = method or self.method
        if method not in CARRY_METHODS:
            raise ValueError(f"sky carry method must be one of {CARRY_METHODS}, got {method!r}")
        H = self.L_measured.shape[0]
        if method == "capture" or (method != "model" and self.moved_deg(l) < 1e-6):
            return self.L_measured
        M = self._model(l, H)
        if method == "model":
            return M
        rho = self._ratio
        if method == "ratio":
            rho = rotate_azimuth(rho, _azimuth_deg(l) - _azimuth_deg(self.l_capture))
        return rho * M

    def shape(self, l, *, height: int | None = None, method: str | None = None) -> np.ndarray:
        """The normalised sky ``L̂`` (horizontal irradiance 1) for the sun ``l``, at ``height``
        rows (a divisor of the measured map's; box-averaged)."""
        L = self.radiance(l, method=method)
        L = _box_down(L, height or L.shape[0])
        return L / horizontal_sky_irradiance(L)

    def to_json(self) -> dict:
        return {
            "source": "measured",
            "carry": self.method,
            "fit_turbidity": self.turbidity,
            "fit_scale": np.asarray(self.scale).tolist(),
            "completion_log_rms": self.log_rms,
            "seen_fraction": self.seen_fraction,
        }


def seen_sky_fraction(sky: np.ndarray, L_sky: np.ndarray) -> float:
    """The share of ``L_sky``'s horizontal irradiance that comes from the texels the capture saw
    (``sky`` mask), the rest being completed."""
    E = horizontal_sky_irradiance(L_sky)
    Es = horizontal_sky_irradiance(L_sky, exclude=~sky)
    return float(np.sum(Es) / np.sum(E))


def load_sky_source(offline_dir, rep: OfflineReport, *, method: str = "ratio") -> SkyShapeSource:
    """The :class:`SkyShapeSource` of an ``ibl-dr offline`` folder: its ``sky_completed.exr``
    and the sky fit and sun of its ``offline.json`` (``rep``, :func:`read_offline`); a
    :class:`KeyError` names a section the file lacks."""
    rep.require("sky", "sun")
    L = read_exr(Path(offline_dir) / "sky_completed.exr", negative="keep").astype(np.float64)
    return SkyShapeSource(
        L_measured=L,
        l_capture=np.asarray(rep.sun.l, dtype=np.float64),
        turbidity=rep.sky.turbidity,
        scale=np.asarray(rep.sky.scale, dtype=np.float64),
        log_rms=rep.sky.completion_log_rms,
        seen_fraction=rep.sky.seen_fraction,
        method=method,
    )
