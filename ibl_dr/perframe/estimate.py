"""Per-frame estimation of the sky irradiance ``Pa`` and the sun irradiance ``Pd`` (RGB) from a
few hundred pixels of diffuse real surfaces.

Reference: T. Jensen, M. S. Andersen and C. B. Madsen, "Real-time image based lighting for
outdoor augmented reality under dynamically changing illumination conditions", GRAPP 2006:
``N`` random pixels of known albedo, sky weight and sun visibility, linear least
squares for ``Pa`` and ``Pd``. The third (sun-bounce) term, the relative weighting, the robust
fit and the degeneracy handling are ours.

Model (docs/CONVENTIONS.md, ../shared/DESIGN.md), per pixel ``i`` and RGB channel ``k``::

    2-term (paper):  I = ρ/π · (c·Pa + s·Pd·max(n·l, 0))
    3-term (ours):   I = ρ/π · (c·Pa + Pd·(s·max(n·l, 0) + b))

``I`` radiance in the capture's linear unit, ``ρ`` albedo, ``c`` the sky weight (fraction of
``Pa`` the point receives), ``s`` ∈ [0, 1] sun visibility, ``b`` the sun-bounce basis (irradiance
of interreflected sunlight per unit ``Pd``). ``Pa``, ``Pd`` come out in the unit of ``I`` times
sr (irradiance). Dividing by ``ρ/π`` turns each pixel into an irradiance observation
``z = π I / ρ = c·Pa + g·Pd`` with the sun regressor ``g = s·max(n·l, 0) (+ b)``, a 2-variable
linear problem per channel that is solved for all three channels at once.

Method (:func:`estimate`)
-------------------------
1. **Validation.** Wrong shapes or dtypes raise :class:`ValueError` naming the argument and
   its shape. Samples with a non-finite input, flagged ``saturated``, a negative intensity, an
   albedo below ``min_albedo``, ``c`` or ``b`` outside [0, 1e6], ``s ∉ [0, 1]``, receiving no
   light under the model (``c = g = 0``) or brighter than 1e100 × the median are dropped and
   counted by reason (``Estimate.dropped``; nothing is repaired silently). A zero intensity is
   a valid measurement (for a lit model pixel it is a gross outlier and rejected as such); a
   channel in which every sample is 0 gives ``Pa = Pd = 0`` there, said in ``reason``.
   Fewer than ``min_samples`` valid samples raise :class:`ValueError` with the counts. The
   observations are then expressed in units of their median (per channel), so every weight
   below is representable whatever the exposure.
2. **Relative residuals.** Pixel noise grows with the signal (shot noise; also albedo and
   geometry errors are multiplicative), so the fit minimises relative residuals
   ``r = (z − ẑ)/ẑ``: weighted least squares with weights ``1/ẑ²`` from the current model
   prediction ``ẑ`` (iterated; weighting by ``1/z²`` of the noisy data would bias the fit low
   and is undefined at ``z = 0``).
3. **Consensus (MSAC: P. H. S. Torr and A. Zisserman, "MLESAC: a new robust estimator with
   application to estimating image geometry", CVIU 78(1), 2000, doi:10.1006/cviu.1999.0832).**
   Candidates: 24 exact solutions of 2-pixel minimal sets, each pairing a pixel of the lower
   half in ``g/c`` (shadow) with one of the upper quarter (or with a directly sunlit pixel when
   fewer are sunlit), and 8 1-pixel sky-only solutions (``Pd = 0``, for overcast data); the
   plain fit weighted by ``1/z²`` only where no candidate is valid. Each is scored by the
   truncated quadratic loss ``Σ min(r², τ²)`` (``τ = consensus_tol``) on a fixed subset of
   ≤ 100 samples; the best per channel starts the refinement. With 30 % outliers a pair is clean
   with probability 0.49, so all 24 are contaminated with probability 1e−7. The pairs come from
   a fixed pseudo-random table: the result is a deterministic function of the input.
4. **Refinement (IRLS with a hard-redescending loss).** Iterate: residuals of the current fit,
   noise scale ``σ̂`` (first ``1.4826·MAD``, then the RMS relative residual of the inliers),
   inliers ``|r| ≤ outlier_cutoff·σ̂``, weighted NNLS on the inliers with weights ``1/ẑ²`` —
   until the inlier set is unchanged (typically 2–3 iterations). This minimises the same truncated
   quadratic as step 3 with a data-driven threshold; because the final fit is an ordinary
   weighted least-squares fit on the inliers, its covariance ``σ̂²(AᵀWA)⁻¹`` is the textbook one
   and is calibrated (tested). ``robust=False`` skips steps 3–4's rejection (all samples kept).
   With ``outlier_cutoff = 4`` a Gaussian inlier is lost with probability 6e−5, while gross
   outliers (a person walking by, a specular highlight, a lit/shadow mix-up: |r| ≳ 0.3) are far
   beyond ``4σ̂`` for any plausible pixel noise. With 30 % of the samples 3× too bright or 0
   the estimates move by < 1 % (``tests/test_estimate.py``).
5. **Non-negative solution** per channel: the 2-variable NNLS in closed form (unconstrained
   solution; if a component is negative, the better of the two 1-variable solutions, which are
   always feasible since every term is non-negative).

Degenerate designs
------------------
* The column-scaled weighted design ``[c, g]`` has condition number
  ``κ = (1 + ρ₁₂)/√(1 − ρ₁₂²)``, ``ρ₁₂`` the cosine between the weighted columns
  (``Estimate.condition_number``: the largest over channels). Its marginal standard errors
  ``σ̂/√(a₁₁(1 − ρ₁₂²))`` and ``σ̂/√(a₂₂(1 − ρ₁₂²))`` grow without bound as the columns become
  collinear (no lit/shadow contrast). Beyond ``κ > cond_max`` (or a zero column) the channel is
  treated as rank-deficient: ``Pd = 0``, ``Pa`` from the sky-only fit, and both sigmas are
  ``inf`` — the data only fix a combination of ``Pa`` and ``Pd``. The sigmas never *vanish* as
  the design degenerates.
* Fewer than ``min_lit_samples`` directly sunlit samples (``s·max(n·l, 0) > 0``; e.g. all in
  shadow): in the 2-term model the sun is not observed; ``Pd = 0``, ``Pd_sigma = inf``, ``Pa``
  from the sky-only fit. The 3-term model still observes the sun through its bounce ``b`` (a low
  sun lighting only walls the camera does not see): ``Pd`` is fitted on ``g = b`` alone when at
  least ``min_lit_samples`` samples have ``b > 0`` (said in ``reason``; ``sun_term_mean`` is then
  the mean ``b``); without bounce either, as the 2-term model (``Pa`` then carries any bounce
  light, said in ``reason``).
* ``sun_above_horizon=False``: only ``Pa`` is solved; ``Pd = 0`` exactly with ``Pd_sigma = 0``.
* The noise scale has a floor ``rel_noise_floor`` (relative; float32 resolution is 6e−8), so
  noise-free data give tiny, not zero, sigmas and a singular design gives ``inf``, not NaN.

``sun_visible`` rule
--------------------
With ``m`` the mean of ``s·max(n·l, 0)`` over the directly sunlit samples (the sun's share of a
typical lit pixel per unit ``Pd``), on the channel sums ``ΣPd``, ``ΣPa``,
``σ = √(Σσ_Pd²)``::

    sun_visible = sun_above_horizon and sun observed and
                  ΣPd ≥ sun_z_min·σ        (the sun is statistically significant, default 3σ)
                  and m·ΣPd ≥ sun_min_fraction·ΣPa   (and adds ≥ 10 % to the sky on lit pixels)

The first condition rejects a phantom ``Pd`` made of noise (overcast: truth 0, the NNLS
estimate is a clipped ``0 ± σ``); the second one a statistically significant but visually
irrelevant sun (thin cloud, model error of a few percent read as sun): shadows with < 10 %
contrast are not worth casting. ``Pd`` itself is reported as estimated (non-negative, bounded by
``max π I/(ρ g)``), whatever the flag.

Cost on 500 samples: ≈ 0.35 ms median on this project's 2-core CPU (:func:`time_estimate`);
pure numpy, channel-first ``(3, N)`` arrays, the 2×2 solves in closed form (no scipy call).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ibl_dr.core.io import json_safe
from ibl_dr.core.kernels import cluster_sums, consensus_loss, gram_stats, hypotheses, nnls2, refine

__all__ = [
    "Estimate",
    "TemporalFilter",
    "estimate",
    "sample_pixels",
    "sun_visible_rule",
    "time_estimate",
]

MODELS = ("2term", "3term")
#: Largest sky weight ``c`` or bounce basis ``b`` accepted (both are O(1) fractions).
MAX_WEIGHT = 1e6
#: Relative prediction floor in the weights ``1/max(ẑ, floor)²`` (units of the median ``z``).
_PRED_FLOOR = 1e-12
_MAX_DYNAMIC_RANGE = 1e100
_RANGE_LABEL = "out of range (c or b outside [0, 1e6], s outside [0, 1])"

# Fixed pseudo-random table for the consensus step (pairs, singles): deterministic results.
_N_PAIRS = 24
_N_SINGLES = 8
_N_SCORE = 100
_TABLE = np.random.default_rng(20060215).random((3, max(_N_PAIRS, _N_SINGLES)))
_MAD_TO_SIGMA = 1.482602218505602  # 1/Φ⁻¹(3/4)


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class Estimate:
    """Result of :func:`estimate` (or of :meth:`TemporalFilter.update`).

    ``Pa``, ``Pd`` ``(3,)`` float64: sky irradiance on an open horizontal surface and sun
    irradiance at normal incidence (RGB, the capture's unit · sr). ``Pa_sigma``, ``Pd_sigma``
    ``(3,)``: standard errors (``inf``: not determined by the data; ``0``: known, e.g. ``Pd``
    with the sun below the horizon). ``sun_visible``: the rule of the module docstring.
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


# --------------------------------------------------------------------------- input checks


def _rgb(name: str, x, n: int, *, scalar_ok: bool) -> np.ndarray:
    """``x`` as float64 ``(3, n)`` (channel-first); ``(n,)`` broadcast if ``scalar_ok``."""
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise ValueError(f"estimate: {name} must be real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64, copy=False)
    if a.shape == (n, 3):
        return a.T
    if scalar_ok and a.shape == (n,):
        return np.broadcast_to(a, (3, n))
    want = f"({n}, 3) or ({n},)" if scalar_ok else f"({n}, 3)"
    raise ValueError(f"estimate: {name} must have shape {want}, got {a.shape}")


def _vec(name: str, x, n: int) -> np.ndarray:
    """``x`` as float64 ``(n,)``."""
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise ValueError(f"estimate: {name} must be real numbers, got dtype {a.dtype}")
    if a.shape != (n,):
        raise ValueError(f"estimate: {name} must have shape ({n},), got {a.shape}")
    return a.astype(np.float64, copy=False)


def _all_valid(It, R, C, S, NL, B, sat, min_albedo) -> bool:
    """Fast path: every sample passes every check (reductions only; NaN fails each test)."""
    ok = It.min() >= 0 and It.max() < np.inf and R.min() >= min_albedo and R.max() < np.inf
    ok = ok and C.min() > 0 and C.max() <= MAX_WEIGHT and S.min() >= 0 and S.max() <= 1
    ok = ok and np.abs(NL).max() < np.inf
    if ok and B is not None:
        ok = B.min() >= 0 and B.max() <= MAX_WEIGHT
    if ok and sat is not None:
        ok = not sat.any()
    return bool(ok)


def _invalid_masks(It, R, C, S, NL, B, G, sat, min_albedo, use_sun):
    """``[(reason, (n,) bool), …]`` in priority order (a sample counts under its first)."""
    finite = np.isfinite(It).all(0) & np.isfinite(R).all(0) & np.isfinite(C).all(0)
    finite &= np.isfinite(S) & np.isfinite(NL)
    if B is not None:
        finite &= np.isfinite(B).all(0)
    rng_bad = ((C < 0) | (C > MAX_WEIGHT)).any(0) | (S < 0) | (S > 1)
    if B is not None:
        rng_bad |= ((B < 0) | (B > MAX_WEIGHT)).any(0)
    no_light = (C <= 0) & (G <= 0) if use_sun else C <= 0
    return [
        ("non-finite input", ~finite),
        ("saturated", sat),
        ("negative intensity", (It < 0).any(0)),
        (f"albedo < {min_albedo:g}", (min_albedo > R).any(0)),
        ("π·I/ρ overflows", ~np.isfinite(np.pi * It / R).all(0)),
        (_RANGE_LABEL, rng_bad),
        ("no light under the model (c = 0 and no sun)", no_light.any(0)),
    ]


def _prepare(I, rho, c, s, n_dot_l, b, saturated, *, min_albedo, use_sun, var=None):
    """Validate shapes, drop invalid samples.

    Returns ``(D, direct, dropped, n_total, V)``: ``D`` ``(3, 3, n_valid)`` stacks the
    irradiance observations ``z = πI/ρ``, the sky column ``c`` and the sun column ``g``
    (channel-first), ``direct`` ``(n_valid,)`` is ``s·max(n·l, 0)``, ``dropped`` counts invalid
    samples by reason, ``V`` ``(2, 3, n_valid)`` the variances of ``c`` and ``g`` (``var``:
    ``(c_var, b_var)`` of the valid samples; ``None`` without)."""
    Ia = np.asarray(I)
    if Ia.ndim != 2 or Ia.shape[1:] != (3,):
        raise ValueError(f"estimate: I must have shape (N, 3), got {Ia.shape}")
    n = Ia.shape[0]
    It = _rgb("I", Ia, n, scalar_ok=False)
    R = _rgb("rho", rho, n, scalar_ok=False)
    C = _rgb("c", c, n, scalar_ok=True)
    S = _vec("s", s, n)
    NL = _vec("n_dot_l", n_dot_l, n)
    B = None if b is None else _rgb("b", b, n, scalar_ok=True)
    sat = None
    if saturated is not None:
        sat = np.asarray(saturated)
        if sat.shape != (n,) or sat.dtype != np.bool_:
            raise ValueError(
                f"estimate: saturated must be a ({n},) bool mask, got {sat.dtype} {sat.shape}"
            )
    direct = S * np.maximum(NL, 0.0)
    dropped: dict[str, int] = {}
    if n and _all_valid(It, R, C, S, NL, B, sat, min_albedo):
        D = np.empty((3, 3, n))
        np.divide(It, R, out=D[0])
        D[0] *= np.pi
        if D[0].max() < np.inf:
            D[1] = C
            D[2] = direct if B is None else direct + B
            return D, direct, dropped, n, None if var is None else var
    G = direct if B is None else direct + B
    bad = np.zeros(n, dtype=bool)
    for label, m in _invalid_masks(It, R, C, S, NL, B, G, sat, min_albedo, use_sun):
        if m is None:
            continue
        new = m & ~bad
        k = int(np.count_nonzero(new))
        if k:
            dropped[label] = k
        bad |= new
    keep = np.flatnonzero(~bad)
    D = np.empty((3, 3, keep.size))
    D[0] = np.pi * It[:, keep] / R[:, keep]
    D[1] = C[:, keep]
    D[2] = np.broadcast_to(G, (3, n))[:, keep]
    return D, direct[keep], dropped, n, None if var is None else var[:, :, keep]


# --------------------------------------------------------------------------- linear algebra


def _sums(w: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Weighted normal-equation sums ``(5, 3)``: ``a11, a12, a22, b1, b2`` per channel, from
    weights ``w`` ``(3, n)`` and the product stack ``M = [cc, cg, gg, cz, gz]`` ``(5, 3, n)``."""
    return np.einsum("kn,fkn->fk", w, M)


def _gram_stats(a11: float, a12: float, a22: float) -> tuple[float, float]:
    """``(1 − ρ₁₂², κ)`` of one channel's weighted design: ``ρ₁₂ = a₁₂/√(a₁₁a₂₂)`` the cosine
    between its two columns, ``κ = (1 + ρ₁₂)/√(1 − ρ₁₂²)`` the condition number of the
    column-scaled design (``inf`` for a zero column or collinear columns). Compiled
    (:func:`ibl_dr.core.kernels.gram_stats`)."""

    return gram_stats(float(a11), float(a12), float(a22))


def _nnls2(sums: np.ndarray, pd_free, cond_max: float) -> np.ndarray:
    """Closed-form weighted NNLS for ``(Pa, Pd)``, each channel on its own.

    ``sums`` ``(5, 3)`` from :func:`_sums`; ``pd_free`` 3 bools (False: ``Pd = 0``). Solved in
    column-scaled form (Gram matrix ``[[1, ρ₁₂], [ρ₁₂, 1]]``): the unconstrained solution if
    both components are ≥ 0, else the better of the 1-variable solutions (always feasible:
    every term is ≥ 0; objective ``−β²`` with ``β = b/√a``). A channel with ``κ > cond_max``
    is solved sky-only (``Pd = 0``) unless its sky column is null (then sun-only). Returns
    ``(5, 3)``: ``Pa``, ``Pd``, ``well`` (both free and determined, 0/1), ``κ``, ``1 − ρ₁₂²``.
    Compiled (:func:`ibl_dr.core.kernels.nnls2`; the IRLS kernel calls it per iteration)."""

    out = np.empty((5, 3))
    nnls2(
        np.ascontiguousarray(sums, dtype=np.float64),
        np.asarray(pd_free, np.bool_),
        float(cond_max),
        out,
    )
    return out


# --------------------------------------------------------------------------- consensus


def _hypotheses(D: np.ndarray, direct: np.ndarray, pd_free_any: bool):
    """Candidate ``(Pa, Pd)`` ``(3, H)`` each and a validity mask ``(3, H)``: exact solutions
    of 2-pixel minimal sets (a pixel of the lower half in ``g/c`` paired with one of the upper
    quarter, or with a directly sunlit one if fewer are sunlit; at fixed pseudo-random ranks),
    and 1-pixel sky-only solutions (``Pd = 0``). The numpy reference of
    :func:`ibl_dr.core.kernels.hypotheses`."""
    z, C, G = D
    n = z.shape[1]
    k = (_TABLE[2, :_N_SINGLES] * n).astype(np.intp)
    if not pd_free_any:
        pa1 = z[:, k] / C[:, k]
        return pa1, np.zeros_like(pa1), np.isfinite(pa1)
    lit = np.flatnonzero(direct)
    n_low = max(n // 2, 1)
    order = np.argsort(G[1] / C[1], kind="stable")
    if 0 < lit.size <= n // 4:  # few sunlit pixels: pair with each of them
        hi_pool = lit
    else:  # many sunlit pixels, or none (the sun seen through its bounce only)
        hi_pool = order[n - n // 4 :]
    lo = order[(_TABLE[0, :_N_PAIRS] * n_low).astype(np.intp)]
    hi = hi_pool[(_TABLE[1, :_N_PAIRS] * hi_pool.size).astype(np.intp)]
    Dp = D[:, :, np.concatenate([lo, hi, k])]
    (zi, ci, gi), (zj, cj, gj) = Dp[:, :, :_N_PAIRS], Dp[:, :, _N_PAIRS : 2 * _N_PAIRS]
    det = ci * gj - cj * gi
    Pa = np.empty((3, _N_PAIRS + _N_SINGLES))
    Pd = np.zeros_like(Pa)
    Pa[:, :_N_PAIRS] = (zi * gj - zj * gi) / det
    Pd[:, :_N_PAIRS] = (ci * zj - cj * zi) / det
    Pa[:, _N_PAIRS:] = Dp[0, :, 2 * _N_PAIRS :] / Dp[1, :, 2 * _N_PAIRS :]
    ok = (Pa >= 0) & (Pd >= 0) & np.isfinite(Pa) & np.isfinite(Pd)
    ok[:, :_N_PAIRS] &= np.abs(det) > 1e-9 * (ci * gj + cj * gi)
    return Pa, Pd, ok


def _hypotheses_fast(D: np.ndarray, direct: np.ndarray, pd_free_any: bool):
    """:func:`_hypotheses`, compiled."""

    z, C, G = (np.ascontiguousarray(x) for x in D)
    return hypotheses(
        z, C, G, np.ascontiguousarray(direct, np.float64), bool(pd_free_any), _TABLE,
        _N_PAIRS, _N_SINGLES,
    )  # fmt: skip


def _consensus_loss_reference(Ds, Pa_h, Pd_h, ok, floor, tol) -> np.ndarray:
    """MSAC loss ``(3, H)`` of the hypotheses ``(3, H)`` on the scoring subset ``Ds``
    ``(3, 3, m)``: ``Σ min(r², τ²)`` of the relative residuals (``inf`` where not ``ok``). The
    numpy reference of the compiled :func:`ibl_dr.core.kernels.consensus_loss`."""
    zs, Cs, Gs = Ds[:, :, None, :]
    pred = Cs * np.where(ok, Pa_h, 0.0)[:, :, None]
    pred += Gs * np.where(ok, Pd_h, 0.0)[:, :, None]
    r = zs - pred
    r /= np.maximum(pred, floor[:, :, None])
    r *= r
    loss = np.minimum(r, tol * tol).sum(-1)
    loss[~ok] = np.inf
    return loss


def _consensus_loss(Ds, Pa_h, Pd_h, ok, floor, tol) -> np.ndarray:
    """:func:`_consensus_loss_reference`, compiled."""

    zs, Cs, Gs = (np.ascontiguousarray(x) for x in Ds)
    return consensus_loss(zs, Cs, Gs, Pa_h, Pd_h, ok, float(floor.flat[0]), float(tol))


def _products(D: np.ndarray) -> np.ndarray:
    """The normal-equation products ``[cc, cg, gg, cz, gz]`` ``(5, 3, n)`` of samples ``D``."""
    z, C, G = D
    return np.stack([C * C, C * G, G * G, C * z, G * z])


def _consensus(D, direct, pd_free, floor, tol, cond_max):
    """Best candidate per channel (``Pa``, ``Pd`` ``(3,)``) by the MSAC loss
    ``Σ min(r², tol²)`` of the relative residuals on a fixed subset of ≤ 100 samples; the
    candidates are :func:`_hypotheses`, or the plain fit weighted by ``1/z²`` in a channel
    where none is valid."""
    z = D[0]
    n = z.shape[1]
    Pa_h, Pd_h, ok = _hypotheses_fast(D, direct, bool(pd_free.any()))
    step = -(-n // _N_SCORE)
    loss = _consensus_loss(D[:, :, ::step], Pa_h, Pd_h, ok, floor, tol)
    best = np.argmin(loss, axis=1)
    ch = np.arange(3)
    Pa, Pd = Pa_h[ch, best], Pd_h[ch, best]
    none = ~ok.any(1)
    if none.any():
        w = 1.0 / np.maximum(z, floor) ** 2
        fit0 = _nnls2(_sums(w, _products(D)), pd_free, cond_max)
        Pa, Pd = np.where(none, fit0[0], Pa), np.where(none, fit0[1], Pd)
    return Pa, Pd


# --------------------------------------------------------------------------- refinement


@dataclass(frozen=True)
class _Fit:
    Pa: np.ndarray
    Pd: np.ndarray
    inliers: np.ndarray  # (3, n) bool
    sums: np.ndarray  # (5, 3) of the final weights
    well: np.ndarray  # (3,) bool
    cond: np.ndarray  # (3,)
    omr2: np.ndarray  # (3,)
    res2: np.ndarray  # (3,) weighted residual sum of squares of the final fit
    iterations: int
    eiv_skipped: bool = False


def _corrected(S: np.ndarray) -> tuple[np.ndarray, bool]:
    """Normal-equation sums less the regressor noise ``Σ w·var`` (errors-in-variables, the
    corrected least-squares estimator of W. A. Fuller, "Measurement Error Models", Wiley
    1987, §1.2). ``S`` ``(5, 3)`` (no correction) or ``(10, 3)``: the sums of ``M`` stacked
    over those of ``M − Mv`` (one pass over the samples). Returns the corrected sums, except in
    a channel where they leave the Gram matrix not positive definite: there the plain ones,
    and ``True`` (skipped)."""
    if S.shape[0] == 5:
        return S, False
    sums, c = S[:5], S[5:]
    ok = []
    for a11, a12, a22 in c[:3].T.tolist():
        ok.append(a11 > 0 and a22 >= 0 and a12 * a12 < a11 * a22 * (1 - 1e-9) + (a22 == 0))
    if all(ok):
        return c, False
    return np.where(ok, c, sums), True


def _refine(D, M, Pa, Pd, pd_free, floor, *, robust, cutoff, noise_floor, cond_max, iters, Mv=None):
    """The reference (numpy) IRLS, which :func:`_refine_fast` runs compiled — from ``(Pa, Pd)``
    ``(3,)``: inliers ``|r| ≤ cutoff·σ̂`` of the relative residuals
    (``σ̂``: 1.4826·MAD first, then the inliers' RMS), weighted NNLS with weights ``1/ẑ²`` on
    them, until the inlier set is unchanged (without rejection: until the solution is) — at
    most ``iters`` times. The weights of the last solve come from the previous iterate; with an
    unchanged inlier set that changes the solution only at second order in the noise."""
    z, C, G = D
    n = z.shape[1]
    MM = M if Mv is None else np.concatenate([M, M - Mv])
    inl = None
    prev = np.stack([Pa, Pd])
    fit = None
    it = 0
    while it < iters:
        it += 1
        pred = C * prev[0, :, None]
        pred += G * prev[1, :, None]
        pf = np.maximum(pred, floor)
        r = z - pred
        r /= pf
        if robust:
            ar = np.abs(r)
            if inl is None:
                scale = _MAD_TO_SIGMA * np.partition(ar, n // 2, axis=1)[:, n // 2]
            else:
                dof = np.maximum(inl.sum(1) - (1 + (fit[2] > 0)), 1)
                scale = np.sqrt(np.einsum("kn,kn,kn->k", r, r, inl) / dof)
            new = ar <= cutoff * np.maximum(scale, noise_floor)[:, None]
        else:
            new = np.ones(z.shape, dtype=bool)
        # weights 1/ẑ² from the prediction, which carries the columns' noise: the correction
        # then removes most of the dilution, not all (~¾ in tests/test_estimate.py); weights
        # from the observations would remove it all but add a bias of their own, ∝ the pixel
        # noise, that the bounce-dominated channels amplify (measured on path-traced frames)
        w = new / (pf * pf)
        sums, skipped = _corrected(_sums(w, MM))
        fit = _nnls2(sums, pd_free, cond_max)
        if robust:
            done = inl is not None and np.array_equal(new, inl)
        else:
            done = bool(np.all(np.abs(fit[:2] - prev) <= 1e-9 * fit[:2]))
        prev, inl = fit[:2], new
        if done:
            break
    Pa, Pd = fit[0].copy(), fit[1].copy()
    r = np.where(inl, (z - C * Pa[:, None] - G * Pd[:, None]) / pf, 0.0)  # √w·(z − ẑ)
    res2 = np.einsum("kn,kn->k", r, r)
    return _Fit(Pa, Pd, inl, sums, fit[2] > 0, fit[3], fit[4], res2, it, skipped)


def _refine_fast(
    D, Pa, Pd, pd_free, floor, *, robust, cutoff, noise_floor, cond_max, iters, V=None
) -> _Fit:
    """:func:`_refine`, compiled (:func:`ibl_dr.core.kernels.refine`); ``V`` ``(2, 3, n)``
    the variances of the ``c`` and ``g`` columns, or None (no correction)."""

    z, C, G = (np.ascontiguousarray(x) for x in D)
    corrected = V is not None
    Vc = np.ascontiguousarray(V[0]) if corrected else z
    Vg = np.ascontiguousarray(V[1]) if corrected else z
    out = refine(
        z, C, G, Vc, Vg, corrected, np.asarray(Pa, np.float64), np.asarray(Pd, np.float64),
        np.asarray(pd_free, np.bool_), float(floor.flat[0]), bool(robust), float(cutoff),
        float(noise_floor), float(cond_max), int(iters), _MAD_TO_SIGMA,
    )  # fmt: skip
    Pa_, Pd_, inl, sums, well, cond, omr2, res2, it, skipped = out
    return _Fit(Pa_, Pd_, inl, sums, well, cond, omr2, res2, int(it), bool(skipped))


def _refine_numpy(
    D, Pa, Pd, pd_free, floor, *, robust, cutoff, noise_floor, cond_max, iters, V=None
) -> _Fit:
    """:func:`_refine` with the arguments of :func:`_refine_fast` (the reference it is tested
    against)."""
    M = _products(D)
    Mv = None  # E[x²] = x̄² + var: what the noisy columns add to the normal equations
    if V is not None:
        Mv = np.zeros_like(M)
        Mv[0], Mv[2] = V[0], V[1]
    return _refine(
        D, M, Pa, Pd, pd_free, floor, robust=robust, cutoff=cutoff, noise_floor=noise_floor,
        cond_max=cond_max, iters=iters, Mv=Mv,
    )  # fmt: skip


def _sigmas(fit: _Fit, pd_free: np.ndarray, noise_floor: float):
    """Standard errors ``(3,)`` of ``Pa``, ``Pd`` from ``σ̂²(AᵀWA)⁻¹`` of the final weighted fit,
    and ``σ̂`` ``(3,)`` (≥ ``noise_floor``). Marginals of the 2-parameter model where ``Pd`` is
    free (``inf`` where it is not determined); of the sky-only model where ``Pd`` is fixed."""
    out = np.empty((3, 3))
    a11s, a22s = fit.sums[0].tolist(), fit.sums[2].tolist()
    n_in = fit.inliers.sum(1).tolist()
    for k in range(3):
        well = bool(fit.well[k])
        dof = n_in[k] - (2 if well else 1)
        s2 = float(fit.res2[k]) / dof if dof > 0 else math.inf
        s2 = max(s2, noise_floor * noise_floor)
        omr2 = float(fit.omr2[k]) if well else 1.0
        a11, a22 = a11s[k], a22s[k]
        den_pa, den_pd = a11 * omr2, a22 * omr2
        v_pa = s2 / den_pa if den_pa > 0 and (well or not pd_free[k]) else math.inf
        v_pd = s2 / den_pd if well and den_pd > 0 else math.inf
        out[:, k] = math.sqrt(v_pa), math.sqrt(v_pd), math.sqrt(s2)
    return out[0], out[1], out[2]


# --------------------------------------------------------------------------- decision


def sun_visible_rule(
    Pa, Pd, Pd_sigma, sun_term_mean: float, *, z_min: float = 3.0, min_fraction: float = 0.1
) -> tuple[bool, str]:
    """The ``sun_visible`` rule of the module docstring, on channel sums. Returns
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


# --------------------------------------------------------------------------- main entry


def estimate(
    I,
    rho,
    c,
    s,
    n_dot_l,
    b=None,
    *,
    model: str | None = None,
    robust: bool = True,
    sun_above_horizon: bool = True,
    saturated=None,
    min_samples: int = 10,
    min_lit_samples: int = 5,
    min_albedo: float = 1e-3,
    outlier_cutoff: float = 4.0,
    consensus_tol: float = 0.1,
    cond_max: float = 1e6,
    rel_noise_floor: float = 1e-6,
    sun_z_min: float = 3.0,
    sun_min_fraction: float = 0.1,
    max_iter: int = 10,
    c_var=None,
    b_var=None,
) -> Estimate:
    """Estimate ``Pa`` and ``Pd`` (RGB) from ``N`` pixel samples (method: module docstring).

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
    sun_z_min, sun_min_fraction : the ``sun_visible`` rule.
    max_iter : IRLS iterations at most.
    c_var, b_var : (N, 3) or (N,) or None — variances of ``c`` and ``b`` where they are Monte
        Carlo estimates (``SE²`` of the path-traced sky weight and bounce): noise in a
        regressor biases least squares (regression dilution: here ``Pa`` up by several % in
        the channel where the bounce dominates); the normal equations are corrected for it
        (module docstring).

    Returns
    -------
    :class:`Estimate` — ``Pa``, ``Pd`` finite and ≥ 0; ``Pd ≤ max π I/(ρ g)`` and
    ``Pa ≤ max π I/(ρ c)`` over the samples used (a property of any weighted NNLS solution).
    """
    if model is None:
        model = "3term" if b is not None else "2term"
    if model not in MODELS:
        raise ValueError(f"estimate: model must be one of {MODELS}, got {model!r}")
    if model == "3term" and b is None:
        raise ValueError("estimate: model='3term' needs the sun-bounce basis b (N, 3)")
    for name, v in (("min_samples", min_samples), ("max_iter", max_iter)):
        if not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"estimate: {name} must be a positive int, got {v!r}")
    sun_up = bool(sun_above_horizon)
    var = _regressor_var(c_var, b_var, np.shape(I)[0], model)
    # candidate solutions divide by pixel values that may be 0; such candidates are discarded
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        D, direct, dropped, n_total, V = _prepare(
            I,
            rho,
            c,
            s,
            n_dot_l,
            b if model == "3term" else None,
            saturated,
            min_albedo=min_albedo,
            use_sun=sun_up,
            var=var,
        )
        return _finish(
            D,
            direct,
            dropped,
            n_total,
            V,
            model=model,
            robust=robust,
            sun_up=sun_up,
            min_samples=min_samples,
            min_lit_samples=min_lit_samples,
            cutoff=outlier_cutoff,
            tol=consensus_tol,
            cond_max=cond_max,
            noise_floor=rel_noise_floor,
            sun_z_min=sun_z_min,
            sun_min_fraction=sun_min_fraction,
            max_iter=max_iter,
        )


def _finish(D, direct, dropped, n_total, V, *, min_samples, **solve):
    """Normalise the valid samples (:func:`_normalise`), refuse too few (``ValueError`` with
    the counts per reason) and solve (:func:`_solve`)."""
    D, direct, zscale, V = _normalise(D, direct, dropped, V)
    n = D.shape[2]
    if n < max(min_samples, 3):
        why = ", ".join(f"{k}: {v}" for k, v in dropped.items()) or "none dropped"
        raise ValueError(
            f"estimate: only {n} of {n_total} samples are valid (need ≥ {min_samples}); "
            f"dropped — {why}"
        )
    return _solve(D, direct, dropped, zscale, V=V, **solve)


# --------------------------------------------------------------------------- packed entry

#: Rows of the channel-first column pack of :func:`estimate_packed`: ``ρ`` 0:3, ``c`` 3:6,
#: ``s`` 6, ``n·l`` 7, ``b`` 8:11, ``var c`` 11:14, ``var b`` 14:17.
PACK_ROWS = 17


def columns_valid(X: np.ndarray, *, min_albedo: float = 1e-3) -> bool:
    """Whether every sample of the column pack ``X`` ``(17, K)`` passes the column checks of
    :func:`estimate` (albedo ≥ ``min_albedo``, ``0 < c ≤ 1e6``, ``s ∈ [0, 1]``, finite ``n·l``,
    ``0 ≤ b ≤ 1e6``, finite variances ≥ 0): then :func:`estimate_packed` may skip them."""
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] != PACK_ROWS:
        raise ValueError(f"columns_valid: X must be ({PACK_ROWS}, K), got {X.shape}")
    if not np.all(np.isfinite(X)):
        return False
    R, C, S, B, V = X[0:3], X[3:6], X[6], X[8:11], X[11:17]
    return bool(
        R.min() >= min_albedo
        and C.min() > 0
        and C.max() <= MAX_WEIGHT
        and S.min() >= 0
        and S.max() <= 1
        and B.min() >= 0
        and B.max() <= MAX_WEIGHT
        and V.min() >= 0
    )


def estimate_packed(
    I, X, *, model: str = "3term", sun_above_horizon: bool = True, c_var: bool, b_var: bool
) -> Estimate:
    """:func:`estimate` (default settings) for ``I`` ``(n, 3)`` and the columns packed
    channel-first in ``X`` ``(17, n)`` (:data:`PACK_ROWS`), when the caller has checked the
    columns once with :func:`columns_valid` (per-frame callers whose columns change only when
    the sun moves): only ``I`` is checked here; a sample that fails is handled exactly as
    :func:`estimate` handles it (this falls back to it). ``c_var``, ``b_var``: use the packed
    variances. No saturated samples: leave them out of ``I`` and ``X``."""
    It = np.asarray(I, dtype=np.float64).T
    n = It.shape[1]
    three = model == "3term"
    ok = It.shape[0] == 3 and X.shape == (PACK_ROWS, n) and n >= 10 and model in MODELS
    if ok:
        ok = bool(It.min() >= 0 and It.max() < np.inf)
    if ok:
        D = np.empty((3, 3, n))
        np.divide(It, X[0:3], out=D[0])
        D[0] *= np.pi
        ok = bool(D[0].max() < np.inf)
    if not ok:
        return estimate(
            np.asarray(I), X[0:3].T, X[3:6].T, X[6], X[7], X[8:11].T if three else None,
            model=model, sun_above_horizon=sun_above_horizon,
            c_var=X[11:14].T if c_var else None, b_var=X[14:17].T if b_var and three else None,
        )  # fmt: skip
    direct = X[6] * np.maximum(X[7], 0.0)
    D[1] = X[3:6]
    if three:
        np.add(X[8:11], direct, out=D[2])
    else:
        D[2] = direct
    V = None
    if c_var or (b_var and three):
        V = np.zeros((2, 3, n))
        if c_var:
            V[0] = X[11:14]
        if b_var and three:
            V[1] = X[14:17]
    kw = _SOLVE_DEFAULTS
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _finish(
            D,
            direct,
            {},
            n,
            V,
            model=model,
            robust=kw["robust"],
            sun_up=bool(sun_above_horizon),
            min_samples=kw["min_samples"],
            min_lit_samples=kw["min_lit_samples"],
            cutoff=kw["outlier_cutoff"],
            tol=kw["consensus_tol"],
            cond_max=kw["cond_max"],
            noise_floor=kw["rel_noise_floor"],
            sun_z_min=kw["sun_z_min"],
            sun_min_fraction=kw["sun_min_fraction"],
            max_iter=kw["max_iter"],
        )


#: :func:`estimate`'s default settings (used by :func:`estimate_packed`).
_SOLVE_DEFAULTS = {
    k: p.default
    for k, p in inspect.signature(estimate).parameters.items()
    if p.default is not inspect.Parameter.empty
}


def _regressor_var(c_var, b_var, n: int, model: str):
    """``(2, 3, N)`` variances of the ``c`` and ``g`` columns, or ``None`` when none given."""
    if c_var is None and (b_var is None or model != "3term"):
        return None
    V = np.zeros((2, 3, n))
    if c_var is not None:
        V[0] = _rgb("c_var", c_var, n, scalar_ok=True)
    if b_var is not None and model == "3term":
        V[1] = _rgb("b_var", b_var, n, scalar_ok=True)
    if not (np.all(np.isfinite(V)) and np.all(V >= 0)):
        raise ValueError("estimate: c_var and b_var must be finite and ≥ 0")
    return V


def _normalise(D, direct, dropped, V=None):
    """Observations in units of their per-channel median (max if that is 0; 1 if all are 0),
    so that every weight ``1/ẑ²`` is representable; samples brighter than ``1e100`` medians are
    dropped (counted in ``dropped``). Returns ``(D, direct, zscale, V)`` (``V`` the regressor
    variances of the kept samples: the columns are not rescaled)."""
    z = D[0]
    n = z.shape[1]
    if n == 0:
        return D, direct, np.ones(3), V
    zscale = np.partition(z, n // 2, axis=1)[:, n // 2]
    zscale = np.where(zscale > 0, zscale, z.max(axis=1))
    zscale = np.where(zscale > 0, zscale, 1.0)
    D[0] /= zscale[:, None]
    extreme = (D[0] > _MAX_DYNAMIC_RANGE).any(0)
    if extreme.any():
        dropped[f"brighter than {_MAX_DYNAMIC_RANGE:g} × the median"] = int(extreme.sum())
        D, direct = D[:, :, ~extreme], direct[~extreme]
        V = None if V is None else V[:, :, ~extreme]
    return D, direct, zscale, V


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


def _full_model_cond(D, fit: _Fit, floor) -> np.ndarray:
    """Condition number ``(3,)`` of the column-scaled ``[c, g]`` design under the final weights
    of a sky-only fit (reported when the sun was left out of the fit)."""
    _, C, G = D
    pf = np.maximum(C * fit.Pa[:, None], floor)
    w = fit.inliers / (pf * pf)
    a11, a12, a22 = (w * C * C).sum(1), (w * C * G).sum(1), (w * G * G).sum(1)
    return np.array([_gram_stats(a11[k], a12[k], a22[k])[1] for k in range(3)])


def _solve(
    D,
    direct,
    dropped,
    zscale,
    *,
    model,
    robust,
    sun_up,
    min_lit_samples,
    cutoff,
    tol,
    cond_max,
    noise_floor,
    sun_z_min,
    sun_min_fraction,
    max_iter,
    V=None,
) -> Estimate:
    """:func:`estimate` on validated samples ``D`` ``(3, 3, n)`` whose observations are in
    units of ``zscale`` ``(3,)`` (see :func:`_prepare`, :func:`_normalise`); ``V``
    ``(2, 3, n)`` the variances of the ``c`` and ``g`` columns, or ``None``."""
    n = D.shape[2]
    notes = []
    observed, note = _sun_observed(
        direct, D[2], sun_up=sun_up, min_lit=min_lit_samples, model=model
    )
    if note:
        notes.append(note)
    D_fit = D
    if not observed:
        D_fit = D.copy()
        D_fit[2] = 0.0
    pd_free = np.full(3, observed)
    z = D_fit[0]
    floor = np.full((3, 1), _PRED_FLOOR)
    V_fit = None
    if V is not None:
        V_fit = V if observed else np.stack([V[0], np.zeros_like(V[1])])
    if robust:
        Pa0, Pd0 = _consensus(D_fit, direct, pd_free, floor, tol, cond_max)
    else:
        w = 1.0 / np.maximum(z, floor) ** 2
        Pa0, Pd0 = _nnls2(_sums(w, _products(D_fit)), pd_free, cond_max)[:2]
    fit = _refine_fast(
        D_fit,
        Pa0,
        Pd0,
        pd_free,
        floor,
        robust=robust,
        cutoff=cutoff,
        noise_floor=noise_floor,
        cond_max=cond_max,
        iters=max_iter,
        V=V_fit,
    )
    if fit.eiv_skipped:
        notes.append(
            "regressor-noise correction skipped: the corrected normal equations were not "
            "positive definite (c / b too noisy)"
        )
    Pa_sigma, Pd_sigma, rel_noise = _sigmas(fit, pd_free, noise_floor)
    if not sun_up:
        Pd_sigma = np.zeros(3)
        condition_number = 1.0
    else:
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
    outl = ~fit.inliers.all(0)
    outlier_fraction = float(np.count_nonzero(outl)) / n
    if robust and outlier_fraction > 0.5:
        notes.append(f"weak consensus: {outlier_fraction:.0%} of the samples rejected")
    dark = ~np.any(D[0] > 0, axis=1)  # (3,): every sample 0 in that channel
    if dark.any():
        names = "".join("RGB"[k] for k in np.flatnonzero(dark))
        notes.append(
            f"no light in {names}: every sample is 0 there (a black frame or a covered lens?)"
        )
    Pa, Pd = fit.Pa * zscale, fit.Pd * zscale  # back to the capture's unit
    Pa_sigma, Pd_sigma = Pa_sigma * zscale, Pd_sigma * zscale
    lit = direct > 0
    if lit.any():
        sun_term_mean = float(direct[lit].mean())
    elif observed:  # through the bounce alone: what the sun adds where it is seen, b
        sun_term_mean = float(D[2].mean())
    else:
        sun_term_mean = 0.0
    visible = False
    if observed:
        visible, why = sun_visible_rule(
            Pa, Pd, Pd_sigma, sun_term_mean, z_min=sun_z_min, min_fraction=sun_min_fraction
        )
        if not visible:
            notes.append("sun not visible: " + why)
    return Estimate(
        Pa=Pa,
        Pd=Pd,
        Pa_sigma=Pa_sigma,
        Pd_sigma=Pd_sigma,
        sun_visible=bool(visible),
        condition_number=condition_number,
        outlier_fraction=outlier_fraction,
        n_used=int(n - np.count_nonzero(outl)),
        model=model,
        reason="; ".join(notes) if notes else "ok",
        n_valid=int(n),
        dropped=dropped,
        rel_noise=rel_noise,
        sun_term_mean=sun_term_mean,
        iterations=fit.iterations,
    )


@functools.lru_cache(maxsize=256)
def _t_factor(replicates: int) -> float:
    """Student-t quantile of ``replicates − 1`` degrees of freedom at the normal's 2σ level,
    over 2 (0 below 2 replicates)."""
    if replicates < 2:
        return 0.0
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.5 + math.erf(2 / math.sqrt(2)) / 2, replicates - 1)) / 2.0


#: :func:`cluster_jackknife` leaves out the replicates that keep less of a parameter's
#: precision than this.
MIN_KEPT_PRECISION = 0.25


@dataclass(frozen=True)
class ClusterSpread:
    """What :func:`cluster_jackknife` found: the jackknife standard errors ``Pa``, ``Pd``
    ``(3,)`` (noise and model error together), the replicates each used ``(3,)`` and the
    number of clusters ``groups``."""

    Pa: np.ndarray
    Pd: np.ndarray
    replicates_pa: np.ndarray
    replicates_pd: np.ndarray
    groups: int

    def model_sigmas(self, noise_pa, noise_pd) -> tuple[np.ndarray, np.ndarray]:
        """``(σ_model_Pa, σ_model_Pd)`` ``(3,)``: the spread beyond the fit's own noise,
        ``√max(0, σ_jk² − σ_noise²)``, times the Student-t factor of its replicates
        (``t_{m−1}(0.97725)/2``): with few clusters the spread is itself uncertain, and this
        keeps ``±2σ`` at the normal's 95.45 %. 0 where fewer than 2 replicates were left."""

        def one(jk, noise, m):
            noise = np.where(np.isfinite(noise), noise, 0.0)
            k = np.array([_t_factor(int(x)) for x in m])
            return k * np.sqrt(np.maximum(jk**2 - noise**2, 0.0))

        return one(self.Pa, noise_pa, self.replicates_pa), one(
            self.Pd, noise_pd, self.replicates_pd
        )


def _dense_labels(labels: np.ndarray) -> np.ndarray:
    """``labels`` renumbered 0 … m−1 in sorted order (``np.unique``'s inverse; a bincount for
    small non-negative labels, the per-frame case)."""
    if labels.size and labels.dtype.kind in "iu" and labels.min() >= 0 and labels.max() < 65536:
        present = np.bincount(labels) > 0
        return (np.cumsum(present) - 1)[labels]
    return np.unique(labels, return_inverse=True)[1].reshape(-1)


def _cluster_sums_numpy(I, X, Pa, Pd, tau, three: bool, lab, G: int) -> np.ndarray:
    """``(5, 3, G)`` per-cluster weighted sums of :func:`cluster_jackknife` (the readable
    reference of :func:`ibl_dr.core.kernels.cluster_sums`): ``Σ w c², Σ w c g, Σ w g², Σ w c z,
    Σ w g z`` with ``w = 1/ẑ²`` on the inliers ``|z/ẑ − 1| ≤ τ``."""
    c = X[3:6]
    g = np.broadcast_to(X[6] * np.maximum(X[7], 0.0), c.shape)
    if three:
        g = g + X[8:11]
    zh = c * Pa[:, None] + g * Pd[:, None]
    ok = zh > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.pi * np.asarray(I, dtype=np.float64).T / X[0:3]
        r = np.where(ok, z / np.where(ok, zh, 1.0) - 1.0, np.inf)
    w = np.where(np.abs(r) <= tau[:, None], 1.0 / np.where(ok, zh, 1.0) ** 2, 0.0)
    z = np.where(w > 0, z, 0.0)  # an outlier's z may be inf: 0·inf would poison the sums
    onehot = np.zeros((lab.size, G))
    onehot[np.arange(lab.size), lab] = 1.0
    wc, wg = w * c, w * g
    return (np.stack([wc * c, wc * g, wg * g, wc * z, wg * z]).reshape(15, -1) @ onehot).reshape(
        5, 3, G
    )


def _cluster_sums(I, X, Pa, Pd, tau, three: bool, lab, G: int) -> np.ndarray:
    """:func:`_cluster_sums_numpy`, compiled (:func:`ibl_dr.core.kernels.cluster_sums`)."""

    out = np.empty((5, 3, G))
    cluster_sums(
        np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(I, dtype=np.float64),
        np.asarray(Pa, np.float64), np.asarray(Pd, np.float64), np.asarray(tau, np.float64),
        bool(three), np.ascontiguousarray(lab, dtype=np.int64), out,
    )  # fmt: skip
    return out


def cluster_jackknife(I, X, est: Estimate, clusters, *, model: str = "3term",
                      cutoff: float = 4.0) -> ClusterSpread:  # fmt: skip
    """Leave-one-cluster-out jackknife of the fit ``est`` (:class:`ClusterSpread`) on samples
    ``I`` ``(n, 3)`` with packed columns ``X`` ``(17, n)`` (:data:`PACK_ROWS`), ``clusters``
    ``(n,)`` int labels (e.g. surface × sunlit): the fit's weighted least squares (weights
    ``1/ẑ²`` of ``est``'s prediction, its inliers ``|r| ≤ cutoff·σ̂``) re-solved without each
    cluster in turn, ``σ² = (m−1)/m Σ_g (θ₍₋g₎ − θ̂)²`` about the all-sample solution ``θ̂``
    over the ``m`` replicates used (Efron & Stein 1981; cluster-robust: samples of one surface
    share its model errors — a sky shape that is wrong lights one wall too much and another
    too little, and the clusters then disagree more than their noise says). Channels where
    ``est`` did not fit ``Pd`` (its sigma 0 or inf) are re-solved for ``Pa`` alone. A replicate
    that keeps less than :data:`MIN_KEPT_PRECISION` of a parameter's precision (its cluster
    held most of the information, e.g. the only shadowed surface for ``Pa``) is left out for
    that parameter — it would measure the noise amplified, not the model's error. Fewer than 2
    clusters give ``inf``."""
    lab = _dense_labels(np.asarray(clusters))
    G = int(lab.max()) + 1 if lab.size else 0
    if G < 2:
        inf = np.full(3, np.inf)
        return ClusterSpread(inf, inf, np.zeros(3, int), np.zeros(3, int), G)
    tau = cutoff * np.maximum(est.rel_noise, 1e-6)
    pd_free = np.isfinite(est.Pd_sigma) & (est.Pd_sigma > 0)
    S = list(_cluster_sums(I, X, est.Pa, est.Pd, tau, model == "3term", lab, G))
    T = [x.sum(axis=1, keepdims=True) for x in S]
    cc, cg, gg, cz, gz = (t - x for t, x in zip(T, S, strict=True))  # leave-one-out sums
    det = cc * gg - cg * cg
    with np.errstate(divide="ignore", invalid="ignore"):
        pa2, pd2 = (gg * cz - cg * gz) / det, (cc * gz - cg * cz) / det
        pa1 = cz / cc
    pa = np.where(pd_free[:, None], pa2, pa1)
    pd = np.where(pd_free[:, None], pd2, 0.0)

    with np.errstate(divide="ignore", invalid="ignore"):  # the all-sample solution
        det_all = T[0] * T[2] - T[1] ** 2
        pa_all = np.where(pd_free[:, None], (T[2] * T[3] - T[1] * T[4]) / det_all, T[3] / T[0])
        pd_all = np.where(pd_free[:, None], (T[0] * T[4] - T[1] * T[3]) / det_all, 0.0)

        # the precision of each parameter a replicate keeps: leaving out a cluster that holds
        # most of it measures the noise amplified, not the model's error
        prec_pa = np.where(pd_free[:, None], det / gg, cc)
        prec_pa_all = np.where(pd_free[:, None], det_all / T[2], T[0])
        keep_pa = prec_pa >= MIN_KEPT_PRECISION * prec_pa_all
        keep_pd = det / cc >= MIN_KEPT_PRECISION * det_all / T[0]

    def jk(v, full, keep):
        keep = keep & np.isfinite(v)
        n = keep.sum(axis=1)
        var = (n - 1) / np.maximum(n, 1) * np.sum(np.where(keep, (v - full) ** 2, 0.0), axis=1)
        return np.where(n >= 2, np.sqrt(var), 0.0), n

    (sd_pa, m_pa), (sd_pd, m_pd) = jk(pa, pa_all, keep_pa), jk(pd, pd_all, keep_pd)
    sd_pd = np.where(pd_free, sd_pd, 0.0)
    m_pd = np.where(pd_free, m_pd, 0)
    return ClusterSpread(sd_pa, sd_pd, m_pa, m_pd, G)


# --------------------------------------------------------------------------- temporal filter


class TemporalFilter:
    """Per-frame smoothing of ``Pa`` and ``Pd`` that keeps up with a passing cloud.

    Six independent scalar Kalman filters (``Pa``, ``Pd`` × RGB) on a random walk. Between
    frames the state variance ``P`` grows by ``Q = (process_rel_sigma·x)²·dt_s + Qₐ``: a small
    relative drift per √s plus an adaptive part ``Qₐ`` learned from the innovations (an
    exponential average, weight ``adapt``, of the excess ``ν² − 4S`` when positive, i.e. of
    innovations beyond 2σ), so that a ramp — the sky darkening as a cloud thickens — is followed
    without lag while steady noise is averaged. The measurement variance ``R`` is the frame's
    ``sigma²`` (at least ``(min_rel_sigma·x)²``); an ``inf`` sigma means no measurement
    (predict only: the state is kept, its variance grows). Gating per quantity: if a channel's
    innovation exceeds ``gate`` standard deviations of ``S = P + Q + R``, the frame's value is
    held back (an outlier frame changes nothing); if the next ``confirm_frames − 1`` frames
    confirm it (beyond the gate, same sign), the filter jumps to the latest measurement
    (``P = R``, ``Qₐ`` = the per-frame change) — a cloud edge (Pd −80 %) is followed on the
    second frame after it.

    ``update(estimate, dt_s)`` returns a copy of ``estimate`` with the filtered ``Pa``, ``Pd``,
    their standard deviations ``√P`` and ``reason`` extended by what the filter did
    (``filtered``, ``held``, ``jumped``)."""

    def __init__(
        self,
        *,
        process_rel_sigma: float = 0.003,
        gate: float = 4.0,
        confirm_frames: int = 2,
        adapt: float = 0.3,
        min_rel_sigma: float = 1e-4,
    ):
        for name, v in (("process_rel_sigma", process_rel_sigma), ("gate", gate)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TemporalFilter: {name} must be finite and > 0, got {v!r}")
        if not (0 <= adapt <= 1):
            raise ValueError(f"TemporalFilter: adapt must be in [0, 1], got {adapt!r}")
        if not isinstance(confirm_frames, int) or confirm_frames < 1:
            raise ValueError(
                f"TemporalFilter: confirm_frames must be an int ≥ 1, got {confirm_frames!r}"
            )
        self.process_rel_sigma = float(process_rel_sigma)
        self.gate = float(gate)
        self.confirm_frames = confirm_frames
        self.adapt = float(adapt)
        self.min_rel_sigma = float(min_rel_sigma)
        self.reset()

    def reset(self) -> None:
        """Forget the state (the next update starts from its measurement)."""
        self._state: dict[str, dict] = {}
        self._last: Estimate | None = None

    def _step(self, key: str, zv, sig, dt_s: float):
        """One scalar-Kalman step for quantity ``key`` (3 channels). Returns ``(x, P, status)``."""
        zv = np.asarray(zv, dtype=np.float64)
        R = np.asarray(sig, dtype=np.float64) ** 2
        measured = np.isfinite(R)
        st = self._state.get(key)
        if st is None:
            st = self._state[key] = {
                "x": np.where(measured, zv, 0.0),
                "P": np.where(measured, R, np.inf),
                "Qa": np.zeros(3),
                "pending": 0,
                "sign": 0.0,
            }
            return st["x"], st["P"], "init"
        x, Qa = st["x"], st["Qa"]
        P = st["P"] + (self.process_rel_sigma * x) ** 2 * dt_s + Qa
        R = np.maximum(np.where(measured, R, 0.0), (self.min_rel_sigma * np.maximum(zv, x)) ** 2)
        R = np.maximum(R, 1e-300)
        fresh = measured & ~np.isfinite(P)  # no state yet in these channels: take the value
        nu = np.where(measured & ~fresh, zv - x, 0.0)
        S = np.where(fresh, 1.0, P + R)
        gated = measured & ~fresh & (np.abs(nu) > self.gate * np.sqrt(S))
        status = "filtered"
        if gated.any():
            k = int(np.argmax(np.where(gated, np.abs(nu) / np.sqrt(S), -1.0)))
            sign = float(np.sign(nu[k]))
            st["pending"] = st["pending"] + 1 if st["pending"] and st["sign"] == sign else 1
            st["sign"] = sign
            if st["pending"] >= self.confirm_frames:
                x = np.where(measured, zv, x)
                Qa = np.where(measured, (nu / self.confirm_frames) ** 2, Qa)
                P = np.where(measured, R, P)
                st["pending"] = 0
                status = "jumped"
            else:
                status = "held"
        else:
            st["pending"] = 0
            K = np.where(fresh, 1.0, np.where(measured, P / S, 0.0))
            x = np.where(fresh, zv, x + K * nu)
            P = np.where(fresh, R, (1.0 - K) * P)
            excess = np.maximum(nu * nu - 4.0 * S, 0.0)
            Qa = np.where(measured & ~fresh, (1 - self.adapt) * Qa + self.adapt * excess, Qa)
        st["x"], st["P"], st["Qa"] = np.maximum(x, 0.0), P, Qa
        return st["x"], P, status

    def update(self, estimate: Estimate, dt_s: float) -> Estimate:
        """Fold one frame's :class:`Estimate` in (``dt_s`` seconds after the previous one)."""
        if not isinstance(estimate, Estimate):
            raise ValueError(f"TemporalFilter.update: expected an Estimate, got {type(estimate)}")
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"TemporalFilter.update: dt_s must be finite and ≥ 0, got {dt_s!r}")

        def parts(sig, noise):  # (the frame's noise, the model's error that does not average)
            sig = np.asarray(sig, dtype=np.float64)
            if noise is None:
                return sig, np.zeros(3)
            noise = np.asarray(noise, dtype=np.float64)
            with np.errstate(invalid="ignore"):
                sys2 = np.where(np.isfinite(sig), np.maximum(sig**2 - noise**2, 0.0), 0.0)
            return noise, sys2

        n_pa, sys_pa = parts(estimate.Pa_sigma, estimate.Pa_sigma_noise)
        n_pd, sys_pd = parts(estimate.Pd_sigma, estimate.Pd_sigma_noise)
        with np.errstate(invalid="ignore", over="ignore"):
            Pa, P_pa, st_a = self._step("Pa", estimate.Pa, n_pa, dt_s)
            Pd, P_pd, st_d = self._step("Pd", estimate.Pd, n_pd, dt_s)
        visible = estimate.sun_visible
        if st_d == "held" and self._last is not None:
            visible = self._last.sun_visible
        out = dataclasses.replace(
            estimate,
            Pa=Pa.copy(),
            Pd=Pd.copy(),
            Pa_sigma=np.sqrt(P_pa + sys_pa),
            Pd_sigma=np.sqrt(P_pd + sys_pd),
            Pa_sigma_noise=np.sqrt(P_pa) if estimate.Pa_sigma_noise is not None else None,
            Pd_sigma_noise=np.sqrt(P_pd) if estimate.Pd_sigma_noise is not None else None,
            sun_visible=bool(visible),
            reason=f"{estimate.reason}; temporal filter: Pa {st_a}, Pd {st_d}",
        )
        self._last = out
        return out


# --------------------------------------------------------------------------- benchmark


def _synthetic(n: int, rng, *, noise: float = 0.01, outliers: float = 0.1):
    """A 3-term sample set (half sunlit) with multiplicative noise and gross outliers."""
    Pa = np.array([0.35, 0.45, 0.6])
    Pd = np.array([1.5, 1.4, 1.2])
    rho = rng.uniform(0.1, 0.9, (n, 3))
    c = rng.uniform(0.2, 1.0, (n, 3))
    s = (rng.random(n) < 0.5).astype(float)
    nl = rng.uniform(-0.2, 1.0, n)
    b = rng.uniform(0.0, 0.2, (n, 3))
    I = rho / np.pi * (c * Pa + Pd * ((s * np.maximum(nl, 0))[:, None] + b))
    I *= 1 + noise * rng.standard_normal((n, 3))
    bad = rng.random(n) < outliers
    I[bad] *= 3.0
    return I, rho, c, s, nl, b


def time_estimate(n: int = 500, repeats: int = 200, *, seed: int = 0) -> float:
    """Median wall time in seconds of one :func:`estimate` call on ``n`` synthetic samples
    (3-term, 1 % noise, 10 % outliers), over ``repeats`` calls."""
    args = _synthetic(n, np.random.default_rng(seed))
    estimate(*args)  # warm-up
    times = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        estimate(*args)
        times[k] = time.perf_counter() - t0
    return float(np.median(times))
