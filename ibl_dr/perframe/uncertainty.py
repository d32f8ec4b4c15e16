"""The model's own error in the per-frame estimate's sigmas: a leave-one-cluster-out jackknife
of the weighted fit over the samples' surfaces, and the Student-t factor of its few replicates.

Jackknife: B. Efron and C. Stein, "The jackknife estimate of variance", Ann. Statist. 9(3), 1981
(centred on the all-sample solution; cluster-robust: samples of one surface share its model
errors). Inputs: radiance ``I`` ``(n, 3)`` and the column pack ``X`` ``(17, n)``
(:mod:`ibl_dr.perframe.pack`); ``Pa``, ``Pd`` and the sigmas ``(3,)`` RGB, in the capture's
unit · sr. Why and how it is used: docs/SKIES.md §4; the textbook sigmas of the fit itself are
:func:`ibl_dr.perframe.irls.fit_sigmas`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ibl_dr.core import kernels
from ibl_dr.perframe.estimate import Estimate
from ibl_dr.perframe.pack import PACK

__all__ = ["MIN_KEPT_PRECISION", "ClusterSpread", "cluster_jackknife", "t_factor"]


@functools.lru_cache(maxsize=256)
def t_factor(replicates: int) -> float:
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
            k = np.array([t_factor(int(x)) for x in m])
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


def cluster_sums_numpy(I, X, Pa, Pd, tau, three: bool, lab, G: int) -> np.ndarray:
    """``(5, 3, G)`` per-cluster weighted sums of :func:`cluster_jackknife` (the readable
    reference of :func:`ibl_dr.core.kernels.cluster_sums`): ``Σ w c², Σ w c g, Σ w g², Σ w c z,
    Σ w g z`` with ``w = 1/ẑ²`` on the inliers ``|z/ẑ − 1| ≤ τ``."""
    c = X[PACK.c]
    g = np.broadcast_to(X[PACK.s] * np.maximum(X[PACK.n_dot_l], 0.0), c.shape)
    if three:
        g = g + X[PACK.b]
    zh = c * Pa[:, None] + g * Pd[:, None]
    ok = zh > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.pi * np.asarray(I, dtype=np.float64).T / X[PACK.rho]
        r = np.where(ok, z / np.where(ok, zh, 1.0) - 1.0, np.inf)
    w = np.where(np.abs(r) <= tau[:, None], 1.0 / np.where(ok, zh, 1.0) ** 2, 0.0)
    z = np.where(w > 0, z, 0.0)  # an outlier's z may be inf: 0·inf would poison the sums
    onehot = np.zeros((lab.size, G))
    onehot[np.arange(lab.size), lab] = 1.0
    wc, wg = w * c, w * g
    return (np.stack([wc * c, wc * g, wg * g, wc * z, wg * z]).reshape(15, -1) @ onehot).reshape(
        5, 3, G
    )


def cluster_sums(I, X, Pa, Pd, tau, three: bool, lab, G: int) -> np.ndarray:
    """:func:`cluster_sums_numpy`, compiled (:func:`ibl_dr.core.kernels.cluster_sums`)."""

    out = np.empty((5, 3, G))
    X = np.ascontiguousarray(X, dtype=np.float64)
    kernels.cluster_sums(
        X[PACK.rho], X[PACK.c], X[PACK.s], X[PACK.n_dot_l], X[PACK.b],
        np.ascontiguousarray(I, dtype=np.float64), np.asarray(Pa, np.float64),
        np.asarray(Pd, np.float64), np.asarray(tau, np.float64), bool(three),
        np.ascontiguousarray(lab, dtype=np.int64), out,
    )  # fmt: skip
    return out


def _leave_one_out(S, pd_free):
    """The leave-one-cluster-out solutions ``(pa, pd)`` ``(3, G)``, the all-sample ones
    ``(3, 1)`` and which replicates keep enough of each parameter's precision, from the
    per-cluster sums ``S`` ``(5, 3, G)`` (2-parameter where ``pd_free``, else ``Pa`` alone)."""
    S = list(S)
    T = [x.sum(axis=1, keepdims=True) for x in S]
    cc, cg, gg, cz, gz = (t - x for t, x in zip(T, S, strict=True))  # leave-one-out sums
    free = pd_free[:, None]
    det = cc * gg - cg * cg
    with np.errstate(divide="ignore", invalid="ignore"):
        pa2, pd2 = (gg * cz - cg * gz) / det, (cc * gz - cg * cz) / det
        pa1 = cz / cc
    pa = np.where(free, pa2, pa1)
    pd = np.where(free, pd2, 0.0)

    with np.errstate(divide="ignore", invalid="ignore"):  # the all-sample solution
        det_all = T[0] * T[2] - T[1] ** 2
        pa_all = np.where(free, (T[2] * T[3] - T[1] * T[4]) / det_all, T[3] / T[0])
        pd_all = np.where(free, (T[0] * T[4] - T[1] * T[3]) / det_all, 0.0)

        # the precision of each parameter a replicate keeps: leaving out a cluster that holds
        # most of it measures the noise amplified, not the model's error
        prec_pa = np.where(free, det / gg, cc)
        prec_pa_all = np.where(free, det_all / T[2], T[0])
        keep_pa = prec_pa >= MIN_KEPT_PRECISION * prec_pa_all
        keep_pd = det / cc >= MIN_KEPT_PRECISION * det_all / T[0]
    return (pa, pa_all, keep_pa), (pd, pd_all, keep_pd)


def _jackknife_sd(v, full, keep):
    """Jackknife standard error ``(3,)`` of the replicates ``v`` ``(3, G)`` kept, about the
    all-sample ``full`` ``(3, 1)`` (0 with fewer than 2), and the replicates used ``(3,)``."""
    keep = keep & np.isfinite(v)
    n = keep.sum(axis=1)
    var = (n - 1) / np.maximum(n, 1) * np.sum(np.where(keep, (v - full) ** 2, 0.0), axis=1)
    return np.where(n >= 2, np.sqrt(var), 0.0), n


def cluster_jackknife(I, X, est: Estimate, clusters, *, model: str = "3term",
                      cutoff: float = 4.0) -> ClusterSpread:  # fmt: skip
    """Leave-one-cluster-out jackknife of the fit ``est`` (:class:`ClusterSpread`) on samples
    ``I`` ``(n, 3)`` with packed columns ``X`` ``(17, n)`` (:data:`ibl_dr.perframe.pack.PACK`),
    ``clusters`` ``(n,)`` int labels (e.g. surface × sunlit): the fit's weighted least squares
    (weights ``1/ẑ²`` of ``est``'s prediction, its inliers ``|r| ≤ cutoff·σ̂``) re-solved without
    each cluster in turn, ``σ² = (m−1)/m Σ_g (θ₍₋g₎ − θ̂)²`` about the all-sample solution ``θ̂``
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
    S = cluster_sums(I, X, est.Pa, est.Pd, tau, model == "3term", lab, G)
    pa_parts, pd_parts = _leave_one_out(S, pd_free)
    (sd_pa, m_pa), (sd_pd, m_pd) = _jackknife_sd(*pa_parts), _jackknife_sd(*pd_parts)
    sd_pd = np.where(pd_free, sd_pd, 0.0)
    m_pd = np.where(pd_free, m_pd, 0)
    return ClusterSpread(sd_pa, sd_pd, m_pa, m_pd, G)
