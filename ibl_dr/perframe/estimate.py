"""Per-frame estimation of the sky irradiance ``Pa`` and the sun irradiance ``Pd`` (RGB) from a
few hundred pixels of diffuse real surfaces.

Reference: T. Jensen, M. S. Andersen and C. B. Madsen, "Real-time image based lighting for
outdoor augmented reality under dynamically changing illumination conditions", GRAPP 2006:
``N`` random pixels of known albedo, sky weight and sun visibility, linear least squares for
``Pa`` and ``Pd``. The third (sun-bounce) term, the relative weighting, the robust fit and the
degeneracy handling are ours. Model (docs/CONVENTIONS.md), per pixel and RGB channel::

    2-term (paper):  I = ρ/π · (c·Pa + s·Pd·max(n·l, 0))
    3-term (ours):   I = ρ/π · (c·Pa + Pd·(s·max(n·l, 0) + b))

``I`` radiance in the capture's linear unit, ``ρ`` albedo, ``c`` the sky weight, ``s`` ∈ [0, 1]
sun visibility, ``b`` the sun-bounce basis (irradiance per unit ``Pd``); ``Pa``, ``Pd`` in the
unit of ``I`` times sr (irradiance). Each pixel is an irradiance observation
``z = πI/ρ = c·Pa + g·Pd``, a 2-variable linear problem per channel.

Steps of :func:`estimate`: input checks (:mod:`ibl_dr.perframe.checks`), consensus
(:mod:`ibl_dr.perframe.consensus`), IRLS refinement and its sigmas (:mod:`ibl_dr.perframe.irls`);
here the degenerate designs and the ``sun_visible`` rule. The method, its degenerate cases and
its cost: docs/ESTIMATE.md, "Method of the solver".
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass, field

import numpy as np

from ibl_dr.core.io import json_safe
from ibl_dr.core.kernels import gram_stats
from ibl_dr.perframe.checks import normalise, prepare, regressor_var
from ibl_dr.perframe.consensus import consensus
from ibl_dr.perframe.irls import (
    Fit,
    fit_sigmas,
    normal_products,
    normal_sums,
    refine_fast,
    solve_nnls2,
)
from ibl_dr.perframe.pack import PACK, PACK_ROWS, columns_of

__all__ = ["MODELS", "Estimate", "estimate", "estimate_packed", "sample_pixels", "sun_visible_rule"]

MODELS = ("2term", "3term")
#: Relative prediction floor in the weights ``1/max(ẑ, floor)²`` (units of the median ``z``).
_PRED_FLOOR = 1e-12


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class Estimate:
    """Result of :func:`estimate` (or of :meth:`ibl_dr.perframe.temporal.TemporalFilter.update`).

    ``Pa``, ``Pd`` ``(3,)`` float64: sky irradiance on an open horizontal surface and sun
    irradiance at normal incidence (RGB, the capture's unit · sr). ``Pa_sigma``, ``Pd_sigma``
    ``(3,)``: standard errors (``inf``: not determined by the data; ``0``: known, e.g. ``Pd``
    with the sun below the horizon). ``sun_visible``: :func:`sun_visible_rule`.
    ``condition_number``: of the column-scaled weighted design ``[c, g]`` (largest over channels;
    1 when only ``Pa`` is solved, ``inf`` when the sun column is null or collinear with the sky
    column). ``outlier_fraction``: share of the valid samples rejected in at least one channel.
    ``n_used``: valid samples used in every channel; ``n_valid``: valid samples; ``dropped``:
    invalid samples by reason. ``rel_noise`` ``(3,)``: the fitted relative noise ``σ̂``.
    ``sun_term_mean``: mean ``s·max(n·l, 0)`` of the directly sunlit samples (0 if none).
    ``model``: ``"2term"`` or ``"3term"``. ``reason``: ``"ok"`` or what limited the estimate.
    ``Pa_sigma_noise``, ``Pd_sigma_noise``: the part of the sigmas that is the samples' noise
    (it averages out over frames; ``None``: all of it), when a caller has added the model's
    own error (:class:`ibl_dr.perframe.estimator.FrameEstimator`: the sky shape); ``sigma_parts``:
    the terms of that sum by name.
    """

    Pa: np.ndarray
    Pd: np.ndarray
    Pa_sigma: np.ndarray
    Pd_sigma: np.ndarray
    sun_visible: bool
    condition_number: float
    outlier_fraction: float
    n_used: int
    model: str
    reason: str
    n_valid: int = 0
    dropped: dict = field(default_factory=dict)
    rel_noise: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sun_term_mean: float = 0.0
    iterations: int = 0
    Pa_sigma_noise: np.ndarray | None = None
    Pd_sigma_noise: np.ndarray | None = None
    sigma_parts: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """JSON-safe dict of every field (lists, floats, ``None`` for ``inf``/NaN)."""
        return {f.name: json_safe(getattr(self, f.name)) for f in dataclasses.fields(self)}


# --------------------------------------------------------------------------- sampling


def sample_pixels(mask: np.ndarray, n: int = 500, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` int arrays of up to ``n`` distinct random pixels where ``mask`` is true.

    ``mask`` ``(H, W)`` bool: pixels of diffuse real surfaces (e.g. the camera G-buffer's diffuse
    mask). Drawn without replacement; with fewer than ``n`` such pixels all of them are returned
    (in random order). ``rng``: a :class:`numpy.random.Generator`, a seed, or ``None``."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"sample_pixels: mask must be (H, W), got shape {mask.shape}")
    if mask.dtype != np.bool_:
        raise ValueError(
            f"sample_pixels: mask must be bool, got dtype {mask.dtype} (shape {mask.shape})"
        )
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"sample_pixels: n must be a non-negative int, got {n!r}")
    rng = np.random.default_rng(rng)
    idx = np.flatnonzero(mask)
    k = min(int(n), idx.size)
    pick = idx[rng.choice(idx.size, size=k, replace=False)] if k else idx[:0]
    rows, cols = np.divmod(pick, mask.shape[1])
    return rows, cols


# --------------------------------------------------------------------------- decision


def sun_visible_rule(
    Pa, Pd, Pd_sigma, sun_term_mean: float, *, z_min: float = 3.0, min_fraction: float = 0.1
) -> tuple[bool, str]:
    """The ``sun_visible`` rule (docs/ESTIMATE.md) on channel sums, with ``σ = √(Σσ_Pd²)``::

        ΣPd ≥ z_min·σ  and  sun_term_mean·ΣPd ≥ min_fraction·ΣPa

    (the sun is significant, and adds ≥ 10 % to the sky on lit pixels). Returns
    ``(visible, why_not)`` (``why_not`` empty when visible)."""
    pd = math.fsum(np.asarray(Pd, np.float64).tolist())
    pa = math.fsum(np.asarray(Pa, np.float64).tolist())
    sig = math.sqrt(math.fsum(x * x for x in np.asarray(Pd_sigma, np.float64).tolist()))
    if not pd > 0:
        return False, "Pd = 0"
    if not pd >= z_min * sig:
        return False, f"Pd not significant (ΣPd/σ = {pd / sig:.3g} < {z_min:g})"
    if not sun_term_mean * pd >= min_fraction * pa:
        ratio = sun_term_mean * pd / pa if pa > 0 else 0.0
        return False, f"sun adds {ratio:.3g} of the sky on lit pixels (< {min_fraction:g})"
    return True, ""


# --------------------------------------------------------------------------- entries


def estimate(I, rho, c, s, n_dot_l, b=None, *, model: str | None = None, robust: bool = True,
             sun_above_horizon: bool = True, saturated=None, min_samples: int = 10,
             min_lit_samples: int = 5, min_albedo: float = 1e-3, outlier_cutoff: float = 4.0,
             consensus_tol: float = 0.1, cond_max: float = 1e6, rel_noise_floor: float = 1e-6,
             sun_z_min: float = 3.0, sun_min_fraction: float = 0.1, max_iter: int = 10,
             c_var=None, b_var=None) -> Estimate:  # fmt: skip
    """Estimate ``Pa`` and ``Pd`` (RGB) from ``N`` pixel samples (method: docs/ESTIMATE.md).

    Parameters
    ----------
    I : (N, 3) — linear radiance of the pixels in the camera frame (≥ 0; capture's unit).
    rho : (N, 3) — albedo in [0, 1]; samples below ``min_albedo`` are dropped.
    c : (N, 3) or (N,) — sky weight (fraction of ``Pa`` received), ≥ 0.
    s : (N,) — sun visibility in [0, 1].
    n_dot_l : (N,) — cosine between the normal and the sun direction (clamped at 0 here).
    b : (N, 3) or (N,) or None — sun-bounce basis (irradiance per unit ``Pd``), ≥ 0.
    model : ``"2term"`` | ``"3term"`` | None — default ``"3term"`` when ``b`` is given, else
        ``"2term"``; ``"2term"`` ignores ``b``.
    robust : reject outliers (consensus + IRLS with hard rejection); False keeps every sample.
    sun_above_horizon : False → only ``Pa`` is solved, ``Pd = 0`` (``Pd_sigma = 0``).
    saturated : (N,) bool or None — samples to drop (clipped in the capture).
    min_samples : fewer valid samples raise :class:`ValueError` (with counts per reason).
    min_lit_samples : fewer directly sunlit samples → sun not observed (``Pd = 0``, σ = inf).
    outlier_cutoff : inlier threshold in units of the fitted relative noise ``σ̂``.
    consensus_tol : relative truncation of the MSAC loss of the consensus step.
    cond_max : condition number above which a channel is rank-deficient (sky-only fit).
    rel_noise_floor : lower bound of ``σ̂`` (relative).
    sun_z_min, sun_min_fraction : the ``sun_visible`` rule (:func:`sun_visible_rule`).
    max_iter : IRLS iterations at most.
    c_var, b_var : (N, 3) or (N,) or None — variances of ``c`` and ``b`` where they are Monte
        Carlo estimates (``SE²`` of the path-traced sky weight and bounce): noise in a
        regressor biases least squares (regression dilution: here ``Pa`` up by several % in
        the channel where the bounce dominates); the normal equations are corrected for it
        (:func:`ibl_dr.perframe.irls.eiv_corrected`).

    Returns
    -------
    :class:`Estimate` — ``Pa``, ``Pd`` finite and ≥ 0; ``Pd ≤ max π I/(ρ g)`` and
    ``Pa ≤ max π I/(ρ c)`` over the samples used (a property of any weighted NNLS solution).
    """
    model = _checked_model(model, b, min_samples, max_iter)
    sun_up = bool(sun_above_horizon)
    var = regressor_var(c_var, b_var, np.shape(I)[0], model)
    # candidate solutions divide by pixel values that may be 0; such candidates are discarded
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        D, direct, dropped, n_total, V = prepare(
            I, rho, c, s, n_dot_l, b if model == "3term" else None, saturated,
            min_albedo=min_albedo, use_sun=sun_up, var=var,
        )  # fmt: skip
        return _finish(
            D, direct, dropped, n_total, V, model=model, robust=robust, sun_up=sun_up,
            min_samples=min_samples, min_lit_samples=min_lit_samples, cutoff=outlier_cutoff,
            tol=consensus_tol, cond_max=cond_max, noise_floor=rel_noise_floor,
            sun_z_min=sun_z_min, sun_min_fraction=sun_min_fraction, max_iter=max_iter,
        )  # fmt: skip


def _checked_model(model, b, min_samples, max_iter) -> str:
    """The model :func:`estimate` fits (``"3term"`` by default when ``b`` is given), after
    checking it and the integer settings (``ValueError`` naming the argument)."""
    if model is None:
        model = "3term" if b is not None else "2term"
    if model not in MODELS:
        raise ValueError(f"estimate: model must be one of {MODELS}, got {model!r}")
    if model == "3term" and b is None:
        raise ValueError("estimate: model='3term' needs the sun-bounce basis b (N, 3)")
    for name, v in (("min_samples", min_samples), ("max_iter", max_iter)):
        if not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"estimate: {name} must be a positive int, got {v!r}")
    return model


def _finish(D, direct, dropped, n_total, V, *, min_samples, **solve):
    """Normalise the valid samples (:func:`ibl_dr.perframe.checks.normalise`), refuse too few
    (``ValueError`` with the counts per reason) and solve (:func:`_solve`)."""
    D, direct, zscale, V = normalise(D, direct, dropped, V)
    n = D.shape[2]
    if n < max(min_samples, 3):
        why = ", ".join(f"{k}: {v}" for k, v in dropped.items()) or "none dropped"
        raise ValueError(
            f"estimate: only {n} of {n_total} samples are valid (need ≥ {min_samples}); "
            f"dropped — {why}"
        )
    return _solve(D, direct, dropped, zscale, V=V, **solve)


#: :func:`estimate`'s default settings.
_SOLVE_DEFAULTS = {
    k: p.default
    for k, p in inspect.signature(estimate).parameters.items()
    if p.default is not inspect.Parameter.empty
}
#: The same, as :func:`_finish` takes them (used by :func:`estimate_packed`).
_PACKED_SOLVE = {
    "robust": _SOLVE_DEFAULTS["robust"],
    "min_samples": _SOLVE_DEFAULTS["min_samples"],
    "min_lit_samples": _SOLVE_DEFAULTS["min_lit_samples"],
    "cutoff": _SOLVE_DEFAULTS["outlier_cutoff"],
    "tol": _SOLVE_DEFAULTS["consensus_tol"],
    "cond_max": _SOLVE_DEFAULTS["cond_max"],
    "noise_floor": _SOLVE_DEFAULTS["rel_noise_floor"],
    "sun_z_min": _SOLVE_DEFAULTS["sun_z_min"],
    "sun_min_fraction": _SOLVE_DEFAULTS["sun_min_fraction"],
    "max_iter": _SOLVE_DEFAULTS["max_iter"],
}


def estimate_packed(
    I, X, *, model: str = "3term", sun_above_horizon: bool = True, c_var: bool, b_var: bool
) -> Estimate:
    """:func:`estimate` (default settings) for ``I`` ``(n, 3)`` and the columns packed
    channel-first in ``X`` ``(17, n)`` (:data:`ibl_dr.perframe.pack.PACK`), when the caller has
    checked the columns once with :func:`ibl_dr.perframe.checks.columns_valid` (per-frame callers
    whose columns change only when the sun moves): only ``I`` is checked here; a sample that
    fails is handled exactly as :func:`estimate` handles it (this falls back to it). ``c_var``,
    ``b_var``: use the packed variances. No saturated samples: leave them out of ``I`` and
    ``X``."""
    It = np.asarray(I, dtype=np.float64).T
    n = It.shape[1]
    three = model == "3term"
    ok = It.shape[0] == 3 and X.shape == (PACK_ROWS, n) and n >= 10 and model in MODELS
    if ok:
        ok = bool(It.min() >= 0 and It.max() < np.inf)
    if ok:
        D = np.empty((3, 3, n))
        np.divide(It, X[PACK.rho], out=D[0])
        D[0] *= np.pi
        ok = bool(D[0].max() < np.inf)
    if not ok:
        cols = columns_of(X, b=three, c_var=c_var, b_var=b_var and three)
        return estimate(np.asarray(I), **cols, model=model, sun_above_horizon=sun_above_horizon)
    direct = X[PACK.s] * np.maximum(X[PACK.n_dot_l], 0.0)
    D[1] = X[PACK.c]
    if three:
        np.add(X[PACK.b], direct, out=D[2])
    else:
        D[2] = direct
    V = None
    if c_var or (b_var and three):
        V = np.zeros((2, 3, n))
        if c_var:
            V[0] = X[PACK.c_var]
        if b_var and three:
            V[1] = X[PACK.b_var]
    sun_up = bool(sun_above_horizon)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _finish(D, direct, {}, n, V, model=model, sun_up=sun_up, **_PACKED_SOLVE)


# --------------------------------------------------------------------------- the solve


def _sun_observed(direct, G, *, sun_up: bool, min_lit: int, model: str) -> tuple[bool, str]:
    """Whether the sun enters the fit, and the note saying why not (or how)."""
    n_lit = int(np.count_nonzero(direct > 0))
    if not sun_up:
        return False, "sun below the horizon: Pd = 0, only Pa solved"
    if n_lit < min_lit:
        n_bounce = int(np.count_nonzero(np.all(G > 0, axis=0)))
        if model == "3term" and n_bounce >= min_lit:
            # every sample in shadow (a low sun behind the buildings) but lit by the sun's
            # bounce: Pd is still observed, through b alone
            return True, (
                f"sun observed through its bounce light only: {n_lit} directly sunlit samples "
                f"(< {min_lit}), {n_bounce} with sun bounce"
            )
        extra = " (Pa includes the sun's bounce light)" if model == "3term" else ""
        return False, (
            f"sun not observed: {n_lit} directly sunlit samples (< {min_lit}); "
            f"Pd = 0, Pd_sigma = inf{extra}"
        )
    return True, ""


def _full_model_cond(D, fit: Fit, floor) -> np.ndarray:
    """Condition number ``(3,)`` of the column-scaled ``[c, g]`` design under the final weights
    of a sky-only fit (reported when the sun was left out of the fit;
    :func:`ibl_dr.core.kernels.gram_stats`)."""
    _, C, G = D
    pf = np.maximum(C * fit.Pa[:, None], floor)
    w = fit.inliers / (pf * pf)
    a11, a12, a22 = (w * C * C).sum(1), (w * C * G).sum(1), (w * G * G).sum(1)
    return np.array([gram_stats(float(a11[k]), float(a12[k]), float(a22[k]))[1] for k in range(3)])


def _start(D_fit, direct, pd_free, floor, *, robust: bool, tol: float, cond_max: float):
    """The starting ``(Pa, Pd)`` ``(3,)`` of the refinement: the consensus
    (:func:`ibl_dr.perframe.consensus.consensus`), or without rejection the plain fit weighted
    by ``1/z²``."""
    if robust:
        return consensus(D_fit, direct, pd_free, floor, tol, cond_max)
    w = 1.0 / np.maximum(D_fit[0], floor) ** 2
    Pa0, Pd0 = solve_nnls2(normal_sums(w, normal_products(D_fit)), pd_free, cond_max)[:2]
    return Pa0, Pd0


def _condition(D, fit: Fit, floor, observed: bool, pd_free, cond_max: float, notes: list):
    """The reported condition number (the largest over channels), noting in ``notes`` the
    channels where the sun column was (nearly) collinear with the sky column."""
    cond = fit.cond if observed else _full_model_cond(D, fit, floor)
    condition_number = float(np.max(cond))
    bad = pd_free & ~fit.well
    if bad.any():
        names = "".join("RGB"[k] for k in np.flatnonzero(bad))
        notes.append(
            f"sun column (nearly) collinear with the sky column in {names} "
            f"(condition number {condition_number:.3g} > {cond_max:g}): Pd = 0 there, "
            "sigmas inf"
        )
    return condition_number


def _data_notes(D, robust: bool, outlier_fraction: float) -> list[str]:
    """Notes on the data: a weak consensus, channels in which every sample is 0."""
    notes = []
    if robust and outlier_fraction > 0.5:
        notes.append(f"weak consensus: {outlier_fraction:.0%} of the samples rejected")
    dark = ~np.any(D[0] > 0, axis=1)  # (3,): every sample 0 in that channel
    if dark.any():
        names = "".join("RGB"[k] for k in np.flatnonzero(dark))
        notes.append(
            f"no light in {names}: every sample is 0 there (a black frame or a covered lens?)"
        )
    return notes


def _sun_term_mean(direct, D, observed: bool) -> float:
    """Mean ``s·max(n·l, 0)`` of the directly sunlit samples; seen through the bounce alone,
    the mean ``g`` (what the sun adds where it is seen); 0 when the sun is not observed."""
    lit = direct > 0
    if lit.any():
        return float(direct[lit].mean())
    if observed:
        return float(D[2].mean())
    return 0.0


def _solve(D, direct, dropped, zscale, *, model, robust, sun_up, min_lit_samples, cutoff,
           tol, cond_max, noise_floor, sun_z_min, sun_min_fraction, max_iter,
           V=None) -> Estimate:  # fmt: skip
    """:func:`estimate` on validated samples ``D`` ``(3, 3, n)`` whose observations are in
    units of ``zscale`` ``(3,)`` (see :func:`ibl_dr.perframe.checks.prepare`,
    :func:`ibl_dr.perframe.checks.normalise`); ``V`` ``(2, 3, n)`` the variances of the ``c``
    and ``g`` columns, or ``None``."""
    n = D.shape[2]
    observed, note = _sun_observed(
        direct, D[2], sun_up=sun_up, min_lit=min_lit_samples, model=model
    )
    notes = [note] if note else []
    D_fit, V_fit = D, V
    if not observed:
        D_fit = D.copy()
        D_fit[2] = 0.0
        V_fit = None if V is None else np.stack([V[0], np.zeros_like(V[1])])
    pd_free = np.full(3, observed)
    floor = np.full((3, 1), _PRED_FLOOR)
    Pa0, Pd0 = _start(D_fit, direct, pd_free, floor, robust=robust, tol=tol, cond_max=cond_max)
    fit = refine_fast(
        D_fit, Pa0, Pd0, pd_free, floor, robust=robust, cutoff=cutoff, noise_floor=noise_floor,
        cond_max=cond_max, iters=max_iter, V=V_fit,
    )  # fmt: skip
    if fit.eiv_skipped:
        notes.append(
            "regressor-noise correction skipped: the corrected normal equations were not "
            "positive definite (c / b too noisy)"
        )
    Pa_sigma, Pd_sigma, rel_noise = fit_sigmas(fit, pd_free, noise_floor)
    if not sun_up:
        Pd_sigma = np.zeros(3)
        condition_number = 1.0
    else:
        condition_number = _condition(D, fit, floor, observed, pd_free, cond_max, notes)
    outl = ~fit.inliers.all(0)
    outlier_fraction = float(np.count_nonzero(outl)) / n
    notes += _data_notes(D, robust, outlier_fraction)
    Pa, Pd = fit.Pa * zscale, fit.Pd * zscale  # back to the capture's unit
    Pa_sigma, Pd_sigma = Pa_sigma * zscale, Pd_sigma * zscale
    sun_term_mean = _sun_term_mean(direct, D, observed)
    visible = False
    if observed:
        visible, why = sun_visible_rule(
            Pa, Pd, Pd_sigma, sun_term_mean, z_min=sun_z_min, min_fraction=sun_min_fraction
        )
        if not visible:
            notes.append("sun not visible: " + why)
    return Estimate(
        Pa=Pa, Pd=Pd, Pa_sigma=Pa_sigma, Pd_sigma=Pd_sigma, sun_visible=bool(visible),
        condition_number=condition_number, outlier_fraction=outlier_fraction,
        n_used=int(n - np.count_nonzero(outl)), model=model,
        reason="; ".join(notes) if notes else "ok", n_valid=int(n), dropped=dropped,
        rel_noise=rel_noise, sun_term_mean=sun_term_mean, iterations=fit.iterations,
    )  # fmt: skip
