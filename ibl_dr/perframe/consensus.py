"""The consensus step of the per-frame estimate: candidate ``(Pa, Pd)`` from minimal sample
sets, scored by the MSAC loss, the best per channel starting the IRLS refinement.

MSAC: P. H. S. Torr and A. Zisserman, "MLESAC: a new robust estimator with application to
estimating image geometry", CVIU 78(1), 2000. Samples ``D`` ``(3, 3, n)`` (``z``, ``c``, ``g``
channel-first, :mod:`ibl_dr.perframe.irls`); 24 2-pixel candidates (a shadowed pixel paired
with a sunlit one) and 8 1-pixel sky-only ones, at the ranks of a fixed pseudo-random table, so
the result is a deterministic function of the input; loss ``Σ min(r², τ²)`` of the relative
residuals on ≤ 100 samples. Method and its numbers: docs/ESTIMATE.md, "Method of the solver".
The numpy functions are the readable reference of the compiled kernels of
:mod:`ibl_dr.core.kernels`.
"""

from __future__ import annotations

import numpy as np

from ibl_dr.core import kernels
from ibl_dr.perframe.irls import normal_products, normal_sums, solve_nnls2

__all__ = [
    "consensus",
    "consensus_loss",
    "consensus_loss_reference",
    "hypotheses",
    "hypotheses_fast",
]

# Fixed pseudo-random table for the consensus step (pairs, singles): deterministic results.
N_PAIRS = 24
N_SINGLES = 8
N_SCORE = 100
TABLE = np.random.default_rng(20060215).random((3, max(N_PAIRS, N_SINGLES)))


def hypotheses(D: np.ndarray, direct: np.ndarray, pd_free_any: bool):
    """Candidate ``(Pa, Pd)`` ``(3, H)`` each and a validity mask ``(3, H)``: exact solutions
    of 2-pixel minimal sets (a pixel of the lower half in ``g/c`` paired with one of the upper
    quarter, or with a directly sunlit one if fewer are sunlit; at fixed pseudo-random ranks),
    and 1-pixel sky-only solutions (``Pd = 0``). The numpy reference of
    :func:`ibl_dr.core.kernels.hypotheses`."""
    z, C, G = D
    n = z.shape[1]
    k = (TABLE[2, :N_SINGLES] * n).astype(np.intp)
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
    lo = order[(TABLE[0, :N_PAIRS] * n_low).astype(np.intp)]
    hi = hi_pool[(TABLE[1, :N_PAIRS] * hi_pool.size).astype(np.intp)]
    Dp = D[:, :, np.concatenate([lo, hi, k])]
    (zi, ci, gi), (zj, cj, gj) = Dp[:, :, :N_PAIRS], Dp[:, :, N_PAIRS : 2 * N_PAIRS]
    det = ci * gj - cj * gi
    Pa = np.empty((3, N_PAIRS + N_SINGLES))
    Pd = np.zeros_like(Pa)
    Pa[:, :N_PAIRS] = (zi * gj - zj * gi) / det
    Pd[:, :N_PAIRS] = (ci * zj - cj * zi) / det
    Pa[:, N_PAIRS:] = Dp[0, :, 2 * N_PAIRS :] / Dp[1, :, 2 * N_PAIRS :]
    ok = (Pa >= 0) & (Pd >= 0) & np.isfinite(Pa) & np.isfinite(Pd)
    ok[:, :N_PAIRS] &= np.abs(det) > 1e-9 * (ci * gj + cj * gi)
    return Pa, Pd, ok


def hypotheses_fast(D: np.ndarray, direct: np.ndarray, pd_free_any: bool):
    """:func:`hypotheses`, compiled."""

    z, C, G = (np.ascontiguousarray(x) for x in D)
    return kernels.hypotheses(
        z, C, G, np.ascontiguousarray(direct, np.float64), bool(pd_free_any), TABLE,
        N_PAIRS, N_SINGLES,
    )  # fmt: skip


def consensus_loss_reference(Ds, Pa_h, Pd_h, ok, floor, tol) -> np.ndarray:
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


def consensus_loss(Ds, Pa_h, Pd_h, ok, floor, tol) -> np.ndarray:
    """:func:`consensus_loss_reference`, compiled."""

    zs, Cs, Gs = (np.ascontiguousarray(x) for x in Ds)
    return kernels.consensus_loss(zs, Cs, Gs, Pa_h, Pd_h, ok, float(floor.flat[0]), float(tol))


def consensus(D, direct, pd_free, floor, tol, cond_max):
    """Best candidate per channel (``Pa``, ``Pd`` ``(3,)``) by the MSAC loss
    ``Σ min(r², tol²)`` of the relative residuals on a fixed subset of ≤ 100 samples; the
    candidates are :func:`hypotheses`, or the plain fit weighted by ``1/z²`` in a channel
    where none is valid."""
    z = D[0]
    n = z.shape[1]
    Pa_h, Pd_h, ok = hypotheses_fast(D, direct, bool(pd_free.any()))
    step = -(-n // N_SCORE)
    loss = consensus_loss(D[:, :, ::step], Pa_h, Pd_h, ok, floor, tol)
    best = np.argmin(loss, axis=1)
    ch = np.arange(3)
    Pa, Pd = Pa_h[ch, best], Pd_h[ch, best]
    none = ~ok.any(1)
    if none.any():
        w = 1.0 / np.maximum(z, floor) ** 2
        fit0 = solve_nnls2(normal_sums(w, normal_products(D)), pd_free, cond_max)
        Pa, Pd = np.where(none, fit0[0], Pa), np.where(none, fit0[1], Pd)
    return Pa, Pd
