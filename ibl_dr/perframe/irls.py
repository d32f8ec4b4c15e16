"""The weighted least squares of the per-frame estimate: the closed-form 2-variable NNLS for
``(Pa, Pd)``, the IRLS refinement with a hard-redescending loss, and the fit's covariance.

Samples come as ``D`` ``(3, 3, n)``: the irradiance observations ``z = πI/ρ``, the sky column
``c`` and the sun column ``g = s·max(n·l, 0) (+ b)``, channel-first (RGB), ``z`` in units of its
per-channel median; weights are ``1/ẑ²`` of the model prediction (relative residuals). Method:
docs/ESTIMATE.md, "Method of the solver" (Jensen, Andersen & Madsen 2006 for the model;
errors-in-variables correction after Fuller 1987). The numpy functions here are the readable
reference of the compiled kernels of :mod:`ibl_dr.core.kernels` (``tests/test_estimate.py``
checks the two agree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibl_dr.core import kernels

__all__ = [
    "MAD_TO_SIGMA",
    "Fit",
    "eiv_corrected",
    "fit_sigmas",
    "normal_products",
    "normal_sums",
    "refine_fast",
    "refine_numpy",
    "refine_reference",
    "solve_nnls2",
]

MAD_TO_SIGMA = 1.482602218505602  # 1/Φ⁻¹(3/4)


def normal_sums(w: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Weighted normal-equation sums ``(5, 3)``: ``a11, a12, a22, b1, b2`` per channel, from
    weights ``w`` ``(3, n)`` and the product stack ``M = [cc, cg, gg, cz, gz]`` ``(5, 3, n)``."""
    return np.einsum("kn,fkn->fk", w, M)


def normal_products(D: np.ndarray) -> np.ndarray:
    """The normal-equation products ``[cc, cg, gg, cz, gz]`` ``(5, 3, n)`` of samples ``D``."""
    z, C, G = D
    return np.stack([C * C, C * G, G * G, C * z, G * z])


def solve_nnls2(sums: np.ndarray, pd_free, cond_max: float) -> np.ndarray:
    """Closed-form weighted NNLS for ``(Pa, Pd)``, each channel on its own.

    ``sums`` ``(5, 3)`` from :func:`normal_sums`; ``pd_free`` 3 bools (False: ``Pd = 0``). Solved
    in column-scaled form (Gram matrix ``[[1, ρ₁₂], [ρ₁₂, 1]]``): the unconstrained solution if
    both components are ≥ 0, else the better of the 1-variable solutions (always feasible:
    every term is ≥ 0; objective ``−β²`` with ``β = b/√a``). A channel with ``κ > cond_max``
    is solved sky-only (``Pd = 0``) unless its sky column is null (then sun-only). Returns
    ``(5, 3)``: ``Pa``, ``Pd``, ``well`` (both free and determined, 0/1), ``κ``, ``1 − ρ₁₂²``.
    Compiled (:func:`ibl_dr.core.kernels.nnls2`; the IRLS kernel calls it per iteration)."""

    out = np.empty((5, 3))
    kernels.nnls2(
        np.ascontiguousarray(sums, dtype=np.float64),
        np.asarray(pd_free, np.bool_),
        float(cond_max),
        out,
    )
    return out


@dataclass(frozen=True)
class Fit:
    """The refined fit: ``Pa``, ``Pd`` ``(3,)``, ``inliers`` ``(3, n)`` bool, ``sums`` ``(5, 3)``
    of the final weights, ``well`` ``(3,)`` bool (both free and determined), ``cond`` ``(3,)``
    the condition number, ``omr2`` ``(3,)`` ``1 − ρ₁₂²``, ``res2`` ``(3,)`` the weighted
    residual sum of squares, the ``iterations`` run and whether the errors-in-variables
    correction was skipped somewhere (``eiv_skipped``)."""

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


def eiv_corrected(S: np.ndarray) -> tuple[np.ndarray, bool]:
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


def _robust_scale(r, inl, fit, n: int) -> np.ndarray:
    """The noise scale ``σ̂`` ``(3,)`` of the relative residuals ``r`` ``(3, n)``: 1.4826·MAD
    before there is an inlier set, then the inliers' RMS (over their degrees of freedom)."""
    if inl is None:
        return MAD_TO_SIGMA * np.partition(np.abs(r), n // 2, axis=1)[:, n // 2]
    dof = np.maximum(inl.sum(1) - (1 + (fit[2] > 0)), 1)
    return np.sqrt(np.einsum("kn,kn,kn->k", r, r, inl) / dof)


def refine_reference(
    D, M, Pa, Pd, pd_free, floor, *, robust, cutoff, noise_floor, cond_max, iters, Mv=None
) -> Fit:
    """The reference (numpy) IRLS, which :func:`refine_fast` runs compiled — from ``(Pa, Pd)``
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
            scale = _robust_scale(r, inl, fit, n)
            new = np.abs(r) <= cutoff * np.maximum(scale, noise_floor)[:, None]
        else:
            new = np.ones(z.shape, dtype=bool)
        # weights 1/ẑ² from the prediction, which carries the columns' noise: the correction
        # then removes most of the dilution, not all (~¾ in tests/test_estimate.py); weights
        # from the observations would remove it all but add a bias of their own, ∝ the pixel
        # noise, that the bounce-dominated channels amplify (measured on path-traced frames)
        w = new / (pf * pf)
        sums, skipped = eiv_corrected(normal_sums(w, MM))
        fit = solve_nnls2(sums, pd_free, cond_max)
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
    return Fit(Pa, Pd, inl, sums, fit[2] > 0, fit[3], fit[4], res2, it, skipped)


def refine_fast(
    D, Pa, Pd, pd_free, floor, *, robust, cutoff, noise_floor, cond_max, iters, V=None
) -> Fit:
    """:func:`refine_reference`, compiled (:func:`ibl_dr.core.kernels.refine`); ``V``
    ``(2, 3, n)`` the variances of the ``c`` and ``g`` columns, or None (no correction)."""

    z, C, G = (np.ascontiguousarray(x) for x in D)
    corrected = V is not None
    Vc = np.ascontiguousarray(V[0]) if corrected else z
    Vg = np.ascontiguousarray(V[1]) if corrected else z
    out = kernels.refine(
        z, C, G, Vc, Vg, corrected, np.asarray(Pa, np.float64), np.asarray(Pd, np.float64),
        np.asarray(pd_free, np.bool_), float(floor.flat[0]), bool(robust), float(cutoff),
        float(noise_floor), float(cond_max), int(iters), MAD_TO_SIGMA,
    )  # fmt: skip
    Pa_, Pd_, inl, sums, well, cond, omr2, res2, it, skipped = out
    return Fit(Pa_, Pd_, inl, sums, well, cond, omr2, res2, int(it), bool(skipped))


def refine_numpy(
    D, Pa, Pd, pd_free, floor, *, robust, cutoff, noise_floor, cond_max, iters, V=None
) -> Fit:
    """:func:`refine_reference` with the arguments of :func:`refine_fast` (the reference it is
    tested against)."""
    M = normal_products(D)
    Mv = None  # E[x²] = x̄² + var: what the noisy columns add to the normal equations
    if V is not None:
        Mv = np.zeros_like(M)
        Mv[0], Mv[2] = V[0], V[1]
    return refine_reference(
        D, M, Pa, Pd, pd_free, floor, robust=robust, cutoff=cutoff, noise_floor=noise_floor,
        cond_max=cond_max, iters=iters, Mv=Mv,
    )  # fmt: skip


def fit_sigmas(fit: Fit, pd_free: np.ndarray, noise_floor: float):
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
