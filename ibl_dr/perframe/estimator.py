"""The per-frame estimate of ``Pa`` and ``Pd`` from a camera frame (Jensen et al. 2006, sec. 5).

A :class:`FrameEstimator` is made once per scene from the offline maps (``ibl-dr offline``): it
picks ``n_candidates`` random candidates of diffuse surfaces once — footprint groups of camera
pixels (the pixels one env-map texel shows) by default — and keeps the per-sun model
inputs at them (:class:`ibl_dr.perframe.samples.SampleBasis`: ``rho``, ``c``, ``s``, ``n·l``, ``b``)
in a :class:`ibl_dr.offline.transport.SunMapCache`, recomputed only when the sun has moved more than
``threshold_deg`` since they were made. Each frame then costs a sun position, ``n_samples``
random candidates (saturated ones excluded first) and one call of
:func:`ibl_dr.perframe.estimate.estimate` on the model::

    I = ρ/π · (c·Pa + Pd·(s·max(n·l, 0) + b))      (3-term; 2-term: without b)

``c`` is the sky weight of the current sky *shape* (``sky="shape"``: the sky the capture
measured, carried to the current sun, :class:`ibl_dr.offline.sky.SkyShapeSource`) or of the paper's
uniform dome (``"uniform"``).
With the sun below the horizon only ``Pa`` is solved (``Pd = 0``) on the uniform-dome ``c``:
no sun direction is used and no basis is computed.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ibl_dr.core.io import json_safe
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.cie import cie_sky_map
from ibl_dr.offline.folder import check_offline_dir, run_offline_hint
from ibl_dr.offline.transport import SunMapCache, footprint_distance_range
from ibl_dr.perframe.checks import columns_valid
from ibl_dr.perframe.estimate import MODELS, Estimate, estimate, estimate_packed
from ibl_dr.perframe.frame_io import Frame
from ibl_dr.perframe.pack import PACK, PACK_ROWS, columns_of, pack_columns
from ibl_dr.perframe.samples import (
    CameraMaps,
    FootprintGroups,
    SampleBasis,
    candidate_pixels,
    footprint_groups,
    group_sun_visibility,
    load_camera_maps,
    sample_basis,
    sky_weight_at,
)
from ibl_dr.perframe.uncertainty import cluster_jackknife
from ibl_dr.scene.spec import Scene, load_scene
from ibl_dr.scene.sun import SunPosition, sun_position

__all__ = ["SKIES", "FrameEstimator", "FrameResult", "check_offline_dir"]

SKIES = ("shape", "uniform")
SAMPLINGS = ("footprint", "pixel")
#: ``reason`` says the model's error dominates when it is over twice the noise and over this
#: share of the estimate (a few percent: the accuracy the estimate aims at).
MODEL_ERROR_NOTE = 0.02
#: Fewer unsaturated candidates than this in a frame is an error (``estimate``'s default
#: ``min_samples``).
_MIN_SAMPLES = 10
#: The sky choice takes another sky shape only when it fits better by this many standard errors
#: of Vuong's statistic (one-sided: a shape that fits equally well wins 2.3 % of the time).
SKY_CHOICE_Z = 2.0


def _relative_residuals(I, X, est, model: str) -> np.ndarray:
    """``(n, 3)`` relative residuals ``(z − ẑ)/ẑ`` of the fit ``est`` on samples ``I`` ``(n, 3)``
    with packed columns ``X`` (:data:`ibl_dr.perframe.pack.PACK`): ``z = πI/ρ``, ``ẑ = c·Pa +
    (s·max(n·l, 0) [+ b])·Pd`` (docs/PERFRAME.md); 0 where ``ẑ ≤ 0`` or ``ρ = 0``."""
    rho = X[PACK.rho].T
    z = np.divide(np.pi * np.asarray(I, dtype=np.float64), rho, out=np.zeros(rho.shape),
                  where=rho > 0)  # fmt: skip
    g = X[PACK.s] * np.maximum(X[PACK.n_dot_l], 0.0)
    g = g[:, None] + (X[PACK.b].T if model == "3term" else 0.0)
    Pd = np.where(np.isfinite(est.Pd), est.Pd, 0.0)
    zh = X[PACK.c].T * est.Pa + g * Pd
    ok = (zh > 0) & (rho > 0)
    return np.where(ok, (z - zh) / np.where(ok, zh, 1.0), 0.0)


@dataclass(frozen=True)
class FrameResult:
    """What :meth:`FrameEstimator.estimate` found for one frame.

    ``estimate``: the :class:`ibl_dr.perframe.estimate.Estimate` (``Pa``, ``Pd``, sigmas, …).
    ``sun``: the solar position at ``time_utc`` (true elevation, azimuth, direction).
    ``l`` ``(3,)``: the sun direction the model inputs were computed for (the cached basis's,
    within ``threshold_deg`` of ``sun.direction``); ``None`` with the sun below the horizon.
    ``basis_recomputed``: whether this frame recomputed the per-sun basis. ``sky``: the ``c``
    used (``"shape"`` | ``"uniform"``; always ``"uniform"`` at night); ``sky_source``: where its
    shape came from (:meth:`ibl_dr.offline.sky.SkyShapeSource.to_json` and ``moved_deg``, the sun's
    distance from the capture's). ``rows``, ``cols``
    ``(n,)``: the sampled pixels. ``n_saturated``: candidates excluded as saturated."""

    estimate: Estimate
    sun: SunPosition
    l: np.ndarray | None
    time_utc: pd.Timestamp
    basis_recomputed: bool
    sky: str
    sky_source: dict
    rows: np.ndarray
    cols: np.ndarray
    n_saturated: int

    def to_json(self) -> dict:
        """``estimate.to_json()`` plus ``sun`` {``elevation_deg``, ``azimuth_deg``,
        ``above_horizon``, ``direction`` (``None`` at night)}, ``l``, ``time`` (UTC ISO 8601),
        ``sky``, ``basis_recomputed``, ``n_samples``, ``n_saturated_candidates``; JSON-safe."""
        out = self.estimate.to_json()
        out.update(
            sun={
                "elevation_deg": self.sun.elevation_deg,
                "apparent_elevation_deg": self.sun.apparent_elevation_deg,
                "azimuth_deg": self.sun.azimuth_deg,
                "above_horizon": self.sun.above_horizon,
                "direction": self.sun.direction if self.sun.above_horizon else None,
            },
            l=self.l,
            time=self.time_utc.isoformat(),
            sky=self.sky,
            sky_source=self.sky_source,
            basis_recomputed=self.basis_recomputed,
            n_samples=len(self.rows),
            n_saturated_candidates=self.n_saturated,
        )
        return json_safe(out)


class FrameEstimator:
    """``Pa``, ``Pd`` per camera frame of ``scene`` from its offline maps (module docstring).

    Parameters
    ----------
    scene : :class:`ibl_dr.scene.spec.Scene` or a scene folder / ``scene.toml`` path.
    offline_dir : the folder ``ibl-dr offline SCENE --out DIR`` wrote (checked by
        :func:`check_offline_dir`).
    n_candidates : candidates (footprint groups, or single camera pixels) of diffuse surfaces at
        which the basis is computed (once per sun position); ``n_samples`` of them are drawn
        per frame.
    model : ``"3term"`` (with the sun bounce ``b``) or ``"2term"`` (the paper's).
    sky : ``"shape"`` or ``"uniform"`` — which sky weight ``c`` (module docstring).
    seed : picks the candidates and seeds the per-frame draws (a generator that advances from
        frame to frame: the same sequence of calls gives the same results).
    threshold_deg : the sun moves this far (degrees) before the basis is recomputed: its sharp
        terms (the sun visibility ``s``, ``n·l``) are traced again for the new sun.
    smooth_threshold_deg : the sun moves this far before the smooth terms (the path-traced
        ``b`` and ``c_shape``, ~96 % of the recompute's time) are traced again; in between they
        are an earlier sun's (at most ``smooth_threshold_deg + threshold_deg`` away: they are
        looked at when the sharp terms are rebuilt). Over 1.4° they change by about their own
        Monte Carlo noise (1 % per candidate, < 0.3 % in the mean, courtyard;
        docs/SEQUENCE.md).
    spp, disc_rays : Mitsuba settings of :func:`ibl_dr.perframe.samples.sample_basis` (samples per
        candidate of ``b`` and ``c_shape``; shadow rays over the solar disc).
    check_cache_key : refuse offline maps made from another version of the scene.
    sampling : ``"footprint"`` (default: the mean radiance of the camera pixels of one env-map
        texel, :class:`ibl_dr.perframe.samples.FootprintGroups`) or ``"pixel"`` (single pixels, the
        paper's).
    smooth_k : ``b`` and ``c_shape`` averaged over this many neighbouring candidates
        (:func:`ibl_dr.perframe.samples.smooth_over_neighbours`; 1: off).
    sky_carry : how the measured sky is carried to another sun
        (:data:`ibl_dr.offline.sky.CARRY_METHODS`; ``"ratio"``, chosen by measurement:
        docs/SKIES.md).

    The estimate corrects for the Monte Carlo noise of ``b`` and ``c_shape`` (their ``SE²``,
    ``c_var`` / ``b_var`` of :func:`ibl_dr.perframe.estimate.estimate`); docs/PERFRAME.md has why.
    """

    def __init__(
        self,
        scene: Scene | str | Path,
        offline_dir,
        *,
        n_candidates: int = 4096,
        n_samples: int = 500,
        model: str = "3term",
        sky: str = "shape",
        seed: int = 0,
        threshold_deg: float = 0.5,
        smooth_threshold_deg: float = 2.0,
        spp: int = 512,
        disc_rays: int = 1,
        check_cache_key: bool = True,
        sampling: str = "footprint",
        smooth_k: int = 8,
        sky_carry: str = "ratio",
    ):
        if model not in MODELS:
            raise ValueError(f"FrameEstimator: model must be one of {MODELS}, got {model!r}")
        if sampling not in SAMPLINGS:
            raise ValueError(
                f"FrameEstimator: sampling must be one of {SAMPLINGS}, got {sampling!r}"
            )
        if sky not in SKIES:
            raise ValueError(f"FrameEstimator: sky must be one of {SKIES}, got {sky!r}")
        for name, v in (("n_candidates", n_candidates), ("n_samples", n_samples), ("spp", spp)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"FrameEstimator: {name} must be a positive int, got {v!r}")
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.scene.require("camera", "the per-frame estimate")
        self.offline_dir = Path(offline_dir)
        self.report = check_offline_dir(
            self.scene, self.offline_dir, check_cache_key=check_cache_key
        )

        W_env, H_env = self._capture_size()
        _, far = footprint_distance_range(self.scene, height=H_env, width=W_env)
        try:
            self.maps: CameraMaps = load_camera_maps(self.offline_dir, far=far, sky_carry=sky_carry)
        except KeyError as exc:
            raise ValueError(
                f"{self.offline_dir / 'offline.json'}: no {exc} entry; "
                f"{run_offline_hint(self.scene, self.offline_dir)}"
            ) from exc
        w, h = self.scene.camera.resolution
        if self.maps.albedo.shape[:2] != (h, w):
            raise ValueError(
                f"{self.offline_dir}: camera maps are {self.maps.albedo.shape[1]}×"
                f"{self.maps.albedo.shape[0]} px, the camera of {self.scene.file} is {w}×{h}; "
                f"{run_offline_hint(self.scene, self.offline_dir)}"
            )
        self.model, self.sky, self.n_samples = model, sky, int(n_samples)
        self.spp, self.disc_rays, self.seed = int(spp), int(disc_rays), int(seed)
        self.smooth_k = int(smooth_k)
        self.sampling = sampling
        self.groups: FootprintGroups | None = None
        if sampling == "footprint":
            self.groups = footprint_groups(
                self.scene, self.maps, far, n=int(n_candidates), seed=seed
            )
            self.rows, self.cols = self.groups.rows, self.groups.cols
        else:
            self.rows, self.cols = candidate_pixels(
                self.maps.diffuse, n=int(n_candidates), seed=seed
            )
        if not smooth_threshold_deg >= threshold_deg:
            raise ValueError(
                f"FrameEstimator: smooth_threshold_deg ({smooth_threshold_deg}) must be ≥ "
                f"threshold_deg ({threshold_deg})"
            )
        self.cache = SunMapCache(self._compute_basis, threshold_deg=threshold_deg)
        self.smooth_cache = SunMapCache(self._compute_smooth, threshold_deg=smooth_threshold_deg)
        self._real = None  # the real scene for the shadow rays
        self._packed = None  # (basis, its packed inputs)
        self._night = None
        self._c_overcast = None  # (c, var c) of the CIE overcast sky, made when first needed
        self._cluster_labels = None  # (the packed basis they were made for, labels (K,))
        self._last_model_sigmas = None  # (the fit, its model sigmas): one jackknife per fit
        self.rng = np.random.default_rng((int(seed), 1))

    def _capture_size(self) -> tuple[int, int]:
        """``(W, H)`` of the capture: ``capture.resolution``, else (it is optional) the size the
        offline step read from the file (``offline.json`` ``capture.shape``)."""
        if self.scene.capture.resolution:
            return tuple(self.scene.capture.resolution)
        shape = self.report.capture_shape
        if not shape:
            raise ValueError(
                f"{self.offline_dir / 'offline.json'}: no capture.shape entry; "
                f"{run_offline_hint(self.scene, self.offline_dir)}"
            )
        return int(shape[1]), int(shape[0])

    @property
    def hw(self) -> tuple[int, int]:
        """The camera's ``(H, W)``: the size every frame must have."""
        w, h = self.scene.camera.resolution
        return h, w

    def _compute_basis(self, l: np.ndarray) -> SampleBasis:
        """The basis for ``l``: the smooth terms of the nearest earlier sun within
        ``smooth_threshold_deg`` (:attr:`smooth_cache`), the sharp ones (``s``, ``n·l``) for
        ``l`` itself."""
        misses = self.smooth_cache.misses
        B = self.smooth_cache.get(l)
        if self.smooth_cache.misses > misses:
            return B  # everything was just traced for this l

        r, q = self.rows, self.cols
        p, n = self.maps.position[r, q], self.maps.normal[r, q]
        if self.groups is not None:
            s = group_sun_visibility(self.scene, self.maps, self.groups, l, mscene=self._mscene())
        else:
            s = R.sun_visibility(self._mscene(), p, n, l, disc_rays=self.disc_rays, seed=self.seed)
        return dataclasses.replace(B, l=np.asarray(l, dtype=np.float64), s=s, n_dot_l=n @ l)

    def _compute_smooth(self, l: np.ndarray) -> SampleBasis:
        B = sample_basis(
            self.scene,
            self.maps,
            self.rows,
            self.cols,
            l,
            spp=self.spp,
            disc_rays=self.disc_rays,
            seed=self.seed,
            smooth_k=self.smooth_k,
        )
        if self.groups is not None:  # sun visibility averaged over each footprint's pixels
            s = group_sun_visibility(self.scene, self.maps, self.groups, B.l, mscene=self._mscene())
            B = dataclasses.replace(B, s=s)
        return B

    def _mscene(self):
        """The real-scene Mitsuba scene for the shadow rays, built on first use."""
        if self._real is None:
            self._real = MS.build(self.scene)
        return self._real

    def reset_draws(self) -> None:
        """Restart the per-frame sample draws from ``seed`` (the next frames draw what a fresh
        estimator's would: common random numbers for comparisons)."""
        self.rng = np.random.default_rng((self.seed, 1))

    def sun_at(self, when: str | _dt.datetime) -> SunPosition:
        """The solar position at the site at ``when`` (ISO 8601 or datetime; a time without an
        offset is local clock time at the site, :func:`ibl_dr.scene.sun.parse_time`)."""
        return sun_position(self.scene.site, when)

    def basis(self, l) -> tuple[SampleBasis, bool]:
        """``(basis, recomputed)``: the :class:`SampleBasis` for sun direction ``l`` ``(3,)``
        from the cache (recomputed when ``l`` is more than ``threshold_deg`` from the cached
        one)."""
        misses = self.cache.misses
        b = self.cache.get(np.asarray(l, dtype=np.float64))
        return b, self.cache.misses > misses

    def _inputs(self, sun: SunPosition):
        """Model inputs at every candidate packed channel-first in one ``(17, K)`` array
        (:data:`ibl_dr.perframe.pack.PACK`; one gather per frame), whether every column
        passes the estimate's checks (:func:`ibl_dr.perframe.checks.columns_valid`, once per
        pack), and ``(l, recomputed, sky)``; at night the uniform-dome ``c``, no sun terms and no
        variances."""
        if not sun.above_horizon:
            if self._night is None:
                r, q = self.rows, self.cols
                X = np.zeros((PACK_ROWS, len(r)))
                X[PACK.rho], X[PACK.c] = self.maps.albedo[r, q].T, self.maps.c_uniform[r, q].T
                self._night = (X, columns_valid(X))
            return (*self._night, None, False, "uniform")
        B, recomputed = self.basis(sun.direction)
        if self._packed is None or self._packed[0] is not B:
            c = B.c_shape if self.sky == "shape" else B.c_uniform
            zero = np.zeros_like(B.b)
            c_var = B.c_shape_var if self.sky == "shape" and B.c_shape_var is not None else zero
            b_var = B.b_var if B.b_var is not None else zero
            X = pack_columns(B.rho, c, B.s, B.n_dot_l, B.b, c_var, b_var)
            self._packed = (B, X, columns_valid(X))
        return self._packed[1], self._packed[2], B.l.copy(), recomputed, self.sky

    def _fit(self, I_k, Xk, sun: SunPosition, sky: str, checked: bool, sat_k, *,
             sun_up: bool | None = None):  # fmt: skip
        """The estimate (:func:`ibl_dr.perframe.estimate.estimate`) of the drawn samples (packed
        columns ``Xk``)."""
        three = self.model == "3term"
        sun_up = sun.above_horizon if sun_up is None else sun_up
        noisy = sun.above_horizon  # Monte Carlo noise of the path-traced columns (dilution)
        use_c_var, use_b_var = noisy and sky == "shape", noisy and three and sun_up
        if checked:  # columns checked once per sun: only the pixels are checked per frame
            return estimate_packed(
                I_k, Xk, model=self.model, sun_above_horizon=sun_up, c_var=use_c_var,
                b_var=use_b_var,
            )  # fmt: skip
        cols = columns_of(Xk, b=three, c_var=use_c_var, b_var=use_b_var)
        return estimate(I_k, **cols, model=self.model, sun_above_horizon=sun_up, saturated=sat_k)

    def overcast_sky_weight(self) -> tuple[np.ndarray, np.ndarray]:
        """``(c, var c)`` ``(K, 3)`` at the candidates for the CIE standard overcast sky (type 1,
        CIE S 011/E:2003): rotationally symmetric, so one for every sun; path-traced once, on
        the first frame that needs it (:meth:`_sky_choice`), at a quarter of ``spp`` (an
        alternative tested against the frame; its Monte Carlo variance enters the fit)."""
        if self._c_overcast is None:
            H = self.maps.sky.L_measured.shape[0]
            shape = cie_sky_map(1, (0.0, 1.0, 0.0), (1.0, 1.0, 1.0), height=H)
            self._c_overcast = sky_weight_at(
                self.scene, self.maps, self.rows, self.cols, shape, spp=max(16, self.spp // 4),
                seed=self.seed + 3, smooth_k=self.smooth_k,
            )  # fmt: skip
        return self._c_overcast

    def _sky_choice(self, I_k, Xk, k, est, sun: SunPosition):
        """The captured sky may not be the frame's: when the sun is not visible, or when the
        samples' surfaces disagree beyond their noise (:meth:`_model_error_dominates`), the
        fit is redone with the CIE overcast sky's ``c``, with the sun and without, and the
        candidate whose samples fit best (smallest relative residual ``σ̂``, median over
        channels; the captured sky on a tie) is kept; the overcast fit with the sun is a candidate
        only when its sun passes the ``sun_visible`` rule — a phantom sun read off a wrong sky shape
        loses to the overcast sky without one. Returns ``(estimate, its packed columns,
        "measured" | "overcast (CIE 1)")``."""
        if est.sun_visible and not self._model_error_dominates(est, I_k, Xk, k, sun):
            return est, Xk, "measured"
        c, c_var = self.overcast_sky_weight()
        Xo = Xk.copy()
        Xo[PACK.c], Xo[PACK.c_var] = c[k].T, c_var[k].T
        own = est if est.sun_visible else self._fit_sky_only(I_k, Xk)
        with_sun = self._fit(I_k, Xo, sun, "shape", False, np.zeros(len(k), bool))
        cands = [(own, "measured", Xk), (with_sun, "overcast (CIE 1)", Xo)]
        cands.append((self._fit_sky_only(I_k, Xo), "overcast (CIE 1)", Xo))
        if not with_sun.sun_visible:  # a sun that fails the rule is no candidate
            del cands[1]
        best = min(range(len(cands)), key=lambda j: (np.median(cands[j][0].rel_noise), j))
        if best == 0 or not self._fits_better(I_k, cands[best][2], cands[best][0], Xk, own):
            return est, Xk, "measured"
        fit, name, X = cands[best]
        sunny = fit is with_sun
        why = (f"sky: the CIE overcast shape{' and the sun' if sunny else ''} fit the frame "
               f"better than the captured sky (relative residual "
               f"{np.median(fit.rel_noise):.3g} vs {np.median(own.rel_noise):.3g})")  # fmt: skip
        base = fit.reason
        if not sunny:  # the sky-only fit's own note ("only Pa solved") says nothing of this sun
            fit, base = dataclasses.replace(fit, Pd_sigma=est.Pd_sigma), est.reason
        return dataclasses.replace(fit, reason=f"{base}; {why}"), X, name

    def _fits_better(self, I_k, Xa, alt, Xk, own) -> bool:
        """Whether the fit ``alt`` (columns ``Xa``) fits the samples better than ``own``
        (columns ``Xk``) beyond their noise: Vuong's (1989) test of two non-nested models on the
        same samples, ``z = √n·mean(d)/sd(d)`` over the samples' differences ``d`` of squared
        relative residuals (summed over channels, each residual capped at 4 ``σ̂``, the fit's
        inlier bound), alternative taken for ``z >`` :data:`SKY_CHOICE_Z`. A near-tie keeps the
        captured sky: on a clear frame a wrong overcast shape can fit as well within the noise
        and read ``Pa`` 50 % low (tests/test_own_data.py)."""
        r_own, r_alt = (
            _relative_residuals(I_k, Xk, own, self.model),
            _relative_residuals(I_k, Xa, alt, self.model),
        )
        cap = 4.0 * np.maximum(np.maximum(own.rel_noise, alt.rel_noise), 1e-6)
        d = np.sum(np.minimum(r_own**2, cap**2) - np.minimum(r_alt**2, cap**2), axis=1)
        sd = d.std(ddof=1)
        return bool(sd > 0 and np.sqrt(len(d)) * d.mean() / sd > SKY_CHOICE_Z)

    def _model_error_dominates(self, est, I_k, Xk, k, sun: SunPosition) -> bool:
        """Whether the model's error between the samples' surfaces (:meth:`_model_sigmas`)
        exceeds twice the noise and :data:`MODEL_ERROR_NOTE` of ``Pa`` in some channel."""
        m_pa, _, _ = self._model_sigmas(est, I_k, Xk, k, sun)
        return bool(np.any((m_pa > 2 * est.Pa_sigma) & (m_pa > MODEL_ERROR_NOTE * np.abs(est.Pa))))

    def _model_sigmas(self, est, I_k, Xk, k, sun: SunPosition):
        """``(σ_Pa, σ_Pd, clusters)`` of the model's error between the samples' surfaces ×
        lit/shadowed (:meth:`ibl_dr.perframe.uncertainty.ClusterSpread.model_sigmas`)."""

        if self._last_model_sigmas is not None and self._last_model_sigmas[0] is est:
            return self._last_model_sigmas[1]  # the same fit, asked by the sky choice first
        spread = cluster_jackknife(I_k, Xk, est, self._clusters(sun)[k], model=self.model)
        if spread.groups < 2:
            out = np.zeros(3), np.zeros(3), spread.groups
        else:
            out = (*spread.model_sigmas(est.Pa_sigma, est.Pd_sigma), spread.groups)
        self._last_model_sigmas = (est, out)
        return out

    def _fit_sky_only(self, I_k, Xk):
        """``Pa`` alone (``Pd = 0``) on the drawn samples (every column checked)."""
        cols = columns_of(Xk, c_var=True)
        return estimate(I_k, **cols, model=self.model, sun_above_horizon=False)

    def _with_model_error(self, est, I_k, Xk, k, sun: SunPosition, sky: str, src: dict):
        """``est`` with the sigmas of the model's own error added to the samples' noise:

        * ``clusters``: the spread beyond the noise of the leave-one-surface-out jackknife over
          the samples' surfaces × lit / shadowed
          (:func:`ibl_dr.perframe.uncertainty.cluster_jackknife`): a wrong sky shape (or any
          model error shared by one surface's samples) makes the surfaces disagree;
        * ``hidden sky``: the sky the capture point did not see (its share ``1 − seen`` of
          ``Pa``) comes from the fitted model, whose error there is taken as its typical
          error on the seen sky, ``e^{log_rms} − 1`` (a scale error of ``c`` that no frame
          can reveal);

        ``σ_Pa = √(σ_noise² + σ_clusters² + σ_hidden²)``, ``σ_Pd = √(σ_noise² + σ_clusters²)``;
        ``sigma_parts`` has each term, ``reason`` says when the model's error dominates."""
        jk_pa, jk_pd, groups = self._model_sigmas(est, I_k, Xk, k, sun)
        hidden = np.zeros(3)
        if sky == "shape" and src.get("selected") == "measured":
            sk = self.maps.sky
            hidden = (1.0 - sk.seen_fraction) * np.expm1(sk.log_rms) * est.Pa
        n_pa, n_pd = est.Pa_sigma, est.Pd_sigma
        pa = np.sqrt(n_pa**2 + jk_pa**2 + hidden**2)
        pd = np.sqrt(n_pd**2 + jk_pd**2)
        parts = {
            "noise": {"Pa": n_pa, "Pd": n_pd},
            "clusters": {"Pa": jk_pa, "Pd": jk_pd, "groups": groups},
            "hidden_sky": {"Pa": hidden},
        }
        reason = est.reason
        model_pa = np.maximum(jk_pa, hidden)
        pd_noise = np.where(np.isfinite(n_pd), n_pd, np.inf)
        big = (model_pa > 2 * n_pa) & (model_pa > MODEL_ERROR_NOTE * np.abs(est.Pa))
        big_pd = (jk_pd > 2 * pd_noise) & (jk_pd > MODEL_ERROR_NOTE * np.abs(est.Pd))
        if big.any() or big_pd.any():
            w = int(np.argmax(model_pa / np.maximum(n_pa, 1e-300)))
            note = (f"the model's error dominates the sigmas (Pa {'RGB'[w]}: noise {n_pa[w]:.3g},"
                    f" between surfaces {jk_pa[w]:.3g}, hidden sky {hidden[w]:.3g})")  # fmt: skip
            reason = note if reason == "ok" else f"{reason}; {note}"
        return dataclasses.replace(
            est, Pa_sigma=pa, Pd_sigma=pd, Pa_sigma_noise=n_pa, Pd_sigma_noise=n_pd,
            sigma_parts=parts, reason=reason,
        )  # fmt: skip

    def _clusters(self, sun: SunPosition) -> np.ndarray:
        """Cluster label per candidate ``(K,)`` for the model's error
        (:func:`ibl_dr.perframe.uncertainty.cluster_jackknife`): its surface × directly sunlit
        or not — the level at which a sky shape's error is shared (patches of one surface share
        it too, and would hide it). Made once per packed basis."""
        key = None if not sun.above_horizon or self._packed is None else self._packed[1]
        if self._cluster_labels is None or self._cluster_labels[0] is not key:
            lab = self.maps.surface_id[self.rows, self.cols].astype(np.int64) * 2
            if key is not None:
                lab = lab + (key[PACK.s] * np.maximum(key[PACK.n_dot_l], 0.0) > 0)
            self._cluster_labels = (key, lab)
        return self._cluster_labels[1]

    def estimate(
        self, frame: Frame | np.ndarray, when: str | _dt.datetime | SunPosition
    ) -> FrameResult:
        """Estimate ``Pa`` and ``Pd`` from ``frame`` (a :class:`Frame` or an ``(H, W, 3)``
        linear-radiance array) taken at ``when`` (see :meth:`sun_at`; or the solar position
        itself, as replay computes a sequence's positions at once).

        Draws ``n_samples`` of the candidates that are not saturated in ``frame`` (all of them
        if fewer) and fits the model; raises :class:`ValueError` for a frame of the wrong size
        or one with fewer than 10 unsaturated candidates."""
        if not isinstance(frame, Frame):
            frame = Frame.from_array(frame)
        if frame.hw != self.hw:
            (h, w), (eh, ew) = frame.hw, self.hw
            raise ValueError(
                f"{frame.name}: frame is {w}×{h} px, the camera of {self.scene.file} is {ew}×{eh}"
            )
        sun = when if isinstance(when, SunPosition) else self.sun_at(when)
        X, checked, l, recomputed, sky = self._inputs(sun)
        if self.groups is None:
            sat = frame.saturated[self.rows, self.cols]
        elif frame.saturated.any():
            sat = self.groups.any(frame.saturated)
        else:
            sat = np.zeros(len(self.rows), dtype=bool)
        usable = np.flatnonzero(~sat)
        if usable.size < _MIN_SAMPLES:
            raise ValueError(
                f"{frame.name}: {int(sat.sum())} of {sat.size} candidate pixels are saturated; "
                f"fewer than {_MIN_SAMPLES} left to estimate from"
            )
        k = self.rng.choice(usable, size=min(self.n_samples, usable.size), replace=False)
        r, q = self.rows[k], self.cols[k]
        if self.groups is None:
            I_k = frame.I[r, q]
        else:
            I_k = self.groups.mean(frame.I, k)
        Xk = np.take(X, k, axis=1)
        est = self._fit(I_k, Xk, sun, sky, checked, sat[k])
        src = {"source": "uniform dome"}
        if sky == "shape" and l is not None:
            src = {**self.maps.sky.to_json(), "moved_deg": self.maps.sky.moved_deg(l),
                   "selected": "measured"}  # fmt: skip
            est, Xk, src["selected"] = self._sky_choice(I_k, Xk, k, est, sun)
        est = self._with_model_error(est, I_k, Xk, k, sun, sky, src)
        return FrameResult(
            estimate=est,
            sun=sun,
            l=l,
            time_utc=sun.time_utc,
            basis_recomputed=recomputed,
            sky=sky,
            sky_source=src,
            rows=r,
            cols=q,
            n_saturated=int(sat.sum()),
        )
