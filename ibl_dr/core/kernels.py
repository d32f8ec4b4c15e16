"""Compiled inner loops (numba) of the per-frame stages: the consensus hypotheses and score
(:mod:`ibl_dr.perframe.consensus`), the IRLS refinement (:mod:`ibl_dr.perframe.irls`) and the
cluster sums of the jackknife (:mod:`ibl_dr.perframe.uncertainty`), the env-map relight of
:mod:`ibl_dr.lighting.relight`, the resolve of a supersampled render
(:mod:`ibl_dr.render.composite`), and the env-map texel lookups of ray directions and of points
seen from the capture point (:func:`ibl_dr.offline.transport.nearest_texel`,
:func:`~ibl_dr.offline.transport.texel_of_points`; ``tests/test_conventions.py`` checks them
against :func:`ibl_dr.core.conventions.pixel_from_direction`).

Each estimate kernel does what the numpy function it names does — those stay as the readable
reference, and ``tests/test_estimate.py`` checks the two agree — in one pass over the samples
per iteration instead of some thirty array operations (why: ``docs/PERFRAME.md``, "Cost of a
frame"). Sums run in sample order, so results equal the reference to rounding, not bit for bit.

Compiled on first use and cached on disk (``cache=True``: ``__pycache__`` beside this file, or
``$NUMBA_CACHE_DIR``); ``error_model="numpy"``: a division by zero gives inf/NaN as in numpy
(the callers discard such candidates), not an exception.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def gram_stats(a11, a12, a22):
    """``(1 − ρ₁₂², κ)`` of one channel's weighted design from its Gram entries: ``ρ₁₂ =
    a₁₂/√(a₁₁a₂₂)`` the cosine between its two columns, ``κ = (1 + ρ₁₂)/√(1 − ρ₁₂²)`` the
    condition number of the column-scaled design (``inf`` for a zero column or collinear
    columns)."""
    if not (0 < a11 < math.inf and 0 < a22 < math.inf):
        return 0.0, math.inf
    r = min(a12 / math.sqrt(a11) / math.sqrt(a22), 1.0)
    omr2 = (1.0 - r) * (1.0 + r)
    if not omr2 > 0:
        return 0.0, math.inf
    return omr2, (1.0 + r) / math.sqrt(omr2)


@njit(cache=True, error_model="numpy")
def nnls2(sums, pd_free, cond_max, out):
    """Closed-form 2-variable NNLS per channel into ``out`` ``(5, 3)`` (the method:
    :func:`ibl_dr.perframe.irls.solve_nnls2`)."""
    for k in range(3):
        a11, a12, a22, b1, b2 = sums[0, k], sums[1, k], sums[2, k], sums[3, k], sums[4, k]
        omr2, cond = gram_stats(a11, a12, a22)
        free = pd_free[k]
        well = free and cond <= cond_max
        d1 = 1.0 / math.sqrt(a11) if 0 < a11 < math.inf else 0.0
        d2 = 1.0 / math.sqrt(a22) if 0 < a22 < math.inf else 0.0
        beta1, beta2 = b1 * d1, b2 * d2
        pa = -1.0
        pd = -1.0
        if well:
            r = a12 * d1 * d2
            pa = (beta1 - r * beta2) / omr2 * d1
            pd = (beta2 - r * beta1) / omr2 * d2
        if not (pa >= 0 and pd >= 0):
            if free and (well or d1 == 0) and beta2 * beta2 > beta1 * beta1:
                pa, pd = 0.0, beta2 * d2
            else:
                pa, pd = beta1 * d1, 0.0
        out[0, k] = pa if pa > 0 else 0.0
        out[1, k] = pd if pd > 0 else 0.0
        out[2, k] = 1.0 if well else 0.0
        out[3, k] = cond
        out[4, k] = omr2


@njit(cache=True, error_model="numpy")
def consensus_loss(zs, Cs, Gs, Pa_h, Pd_h, ok, floor, tol):
    """MSAC loss ``(3, H)`` of the hypotheses on the scoring subset (``zs``, ``Cs``, ``Gs``
    ``(3, m)``): the loss of :func:`ibl_dr.perframe.consensus.consensus` (``inf`` where not
    ``ok``)."""
    H = Pa_h.shape[1]
    m = zs.shape[1]
    t2 = tol * tol
    loss = np.empty((3, H))
    for k in range(3):
        for h in range(H):
            if not ok[k, h]:
                loss[k, h] = math.inf
                continue
            pa, pd = Pa_h[k, h], Pd_h[k, h]
            acc = 0.0
            for i in range(m):
                pred = Cs[k, i] * pa + Gs[k, i] * pd
                r = (zs[k, i] - pred) / max(pred, floor)
                acc += min(r * r, t2)
            loss[k, h] = acc
    return loss


@njit(cache=True, error_model="numpy", inline="always")
def _residuals(z, C, G, pa, pd, floor, k, pf, r):
    """Channel ``k``'s floored prediction ``pf`` and relative residuals ``r`` ``(3, n)`` at
    ``(pa, pd)``."""
    for i in range(z.shape[1]):
        pred = C[k, i] * pa + G[k, i] * pd
        p = max(pred, floor)
        pf[k, i] = p
        r[k, i] = (z[k, i] - pred) / p


@njit(cache=True, error_model="numpy", inline="always")
def _inliers(r, inl, have_inl, well, k, cutoff, noise_floor, mad_to_sigma, ar, new):
    """Channel ``k``'s inliers ``new`` ``|r| ≤ cutoff·σ̂``: ``σ̂`` 1.4826·MAD before there is an
    inlier set ``inl``, then the inliers' RMS (``well``: both parameters were fitted)."""
    n = r.shape[1]
    if not have_inl:
        for i in range(n):
            ar[i] = abs(r[k, i])
        scale = mad_to_sigma * np.partition(ar, n // 2)[n // 2]
    else:
        cnt = 0
        acc = 0.0
        for i in range(n):
            if inl[k, i]:
                cnt += 1
                acc += r[k, i] * r[k, i]
        dof = max(cnt - (2 if well else 1), 1)
        scale = math.sqrt(acc / dof)
    thr = cutoff * max(scale, noise_floor)
    for i in range(n):
        new[k, i] = abs(r[k, i]) <= thr


@njit(cache=True, error_model="numpy", inline="always")
def _channel_sums(z, C, G, Vc, Vg, corrected, pf, new, k, sums):
    """Channel ``k``'s normal-equation sums ``cc, cg, gg, cz, gz`` into ``sums[:, k]`` with weights
    ``1/pf²`` on the inliers ``new``; ``corrected``: less the regressor variances (the
    errors-in-variables correction of :func:`ibl_dr.perframe.irls.eiv_corrected`). Returns
    whether the correction was skipped (it would leave the Gram matrix not positive definite)."""
    s_cc = s_cg = s_gg = s_cz = s_gz = 0.0
    v_cc = v_gg = 0.0
    for i in range(z.shape[1]):
        if new[k, i]:
            w = 1.0 / (pf[k, i] * pf[k, i])
            c, g, zz = C[k, i], G[k, i], z[k, i]
            s_cc += w * (c * c)
            s_cg += w * (c * g)
            s_gg += w * (g * g)
            s_cz += w * (c * zz)
            s_gz += w * (g * zz)
            if corrected:
                v_cc += w * Vc[k, i]
                v_gg += w * Vg[k, i]
    sums[0, k], sums[1, k], sums[2, k], sums[3, k], sums[4, k] = s_cc, s_cg, s_gg, s_cz, s_gz
    if not corrected:
        return False
    a11, a22 = s_cc - v_cc, s_gg - v_gg
    good = a11 > 0 and a22 >= 0
    good = good and s_cg * s_cg < a11 * a22 * (1 - 1e-9) + (1.0 if a22 == 0 else 0.0)
    if good:
        sums[0, k], sums[2, k] = a11, a22
    return not good


@njit(cache=True, error_model="numpy", inline="always")
def _converged(robust, have_inl, new, inl, fit, prev_pa, prev_pd):
    """Whether the IRLS is done: the inlier set unchanged (robust), else the solution."""
    if robust:
        if not have_inl:
            return False
        for k in range(3):
            for i in range(new.shape[1]):
                if new[k, i] != inl[k, i]:
                    return False
        return True
    done = True
    for k in range(3):
        if not (abs(fit[0, k] - prev_pa[k]) <= 1e-9 * fit[0, k]):
            done = False
        if not (abs(fit[1, k] - prev_pd[k]) <= 1e-9 * fit[1, k]):
            done = False
    return done


@njit(cache=True, error_model="numpy")
def refine(z, C, G, Vc, Vg, corrected, Pa, Pd, pd_free, floor, robust, cutoff, noise_floor,
           cond_max, iters, mad_to_sigma):  # fmt: skip
    """IRLS of :func:`ibl_dr.perframe.irls.refine_reference`, the normal-equation sums formed on
    the fly (``cc, cg, gg, cz, gz``); ``corrected``: subtract the regressor variances ``Vc``,
    ``Vg`` ``(3, n)`` from ``cc``, ``gg`` (errors in variables). Returns ``(Pa, Pd, inliers (3,
    n), sums (5, 3), well (3,), cond (3,), omr2 (3,), res2 (3,), iterations, eiv_skipped)``."""
    n = z.shape[1]
    prev_pa = Pa.copy()
    prev_pd = Pd.copy()
    inl = np.zeros((3, n), np.bool_)
    new = np.zeros((3, n), np.bool_)
    pf = np.empty((3, n))
    r = np.empty((3, n))
    ar = np.empty(n)
    fit = np.zeros((5, 3))
    sums = np.zeros((5, 3))
    have_inl = False
    skipped = False
    it = 0
    while it < iters:
        it += 1
        skipped = False
        for k in range(3):
            _residuals(z, C, G, prev_pa[k], prev_pd[k], floor, k, pf, r)
            if robust:
                well = fit[2, k] > 0
                _inliers(r, inl, have_inl, well, k, cutoff, noise_floor, mad_to_sigma, ar, new)
            else:
                new[k, :] = True
            if _channel_sums(z, C, G, Vc, Vg, corrected, pf, new, k, sums):
                skipped = True
        nnls2(sums, pd_free, cond_max, fit)
        done = _converged(robust, have_inl, new, inl, fit, prev_pa, prev_pd)
        for k in range(3):
            prev_pa[k] = fit[0, k]
            prev_pd[k] = fit[1, k]
        inl[:] = new
        have_inl = True
        if done:
            break
    res2 = np.zeros(3)
    for k in range(3):
        for i in range(n):
            if inl[k, i]:
                e = (z[k, i] - C[k, i] * fit[0, k] - G[k, i] * fit[1, k]) / pf[k, i]
                res2[k] += e * e
    return (fit[0].copy(), fit[1].copy(), inl, sums.copy(), fit[2] > 0, fit[3].copy(),
            fit[4].copy(), res2, it, skipped)  # fmt: skip


@njit(cache=True, error_model="numpy")
def hypotheses(z, C, G, direct, pd_free_any, table, n_pairs, n_singles):
    """Candidate ``(Pa, Pd, ok)`` ``(3, H)`` of :func:`ibl_dr.perframe.consensus.hypotheses`
    (``table`` its fixed pseudo-random table)."""
    n = z.shape[1]
    H = n_pairs + n_singles
    Pa = np.zeros((3, H))
    Pd = np.zeros((3, H))
    ok = np.zeros((3, H), np.bool_)
    ks = np.empty(n_singles, np.int64)
    for j in range(n_singles):
        ks[j] = int(table[2, j] * n)
    if not pd_free_any:
        Pa1 = np.empty((3, n_singles))
        ok1 = np.zeros((3, n_singles), np.bool_)
        for c in range(3):
            for j in range(n_singles):
                v = z[c, ks[j]] / C[c, ks[j]]
                Pa1[c, j] = v
                ok1[c, j] = np.isfinite(v)
        return Pa1, np.zeros((3, n_singles)), ok1
    n_lit = 0
    for i in range(n):
        if direct[i] != 0:
            n_lit += 1
    n_low = max(n // 2, 1)
    order = np.argsort(G[1] / C[1], kind="mergesort")
    if 0 < n_lit <= n // 4:
        hi_pool = np.empty(n_lit, np.int64)
        m = 0
        for i in range(n):
            if direct[i] != 0:
                hi_pool[m] = i
                m += 1
    else:
        hi_pool = order[n - n // 4 :]
    for j in range(n_pairs):
        a = order[int(table[0, j] * n_low)]
        b = hi_pool[int(table[1, j] * hi_pool.size)]
        for c in range(3):
            zi, ci, gi = z[c, a], C[c, a], G[c, a]
            zj, cj, gj = z[c, b], C[c, b], G[c, b]
            det = ci * gj - cj * gi
            pa = (zi * gj - zj * gi) / det
            pd = (ci * zj - cj * zi) / det
            Pa[c, j], Pd[c, j] = pa, pd
            good = pa >= 0 and pd >= 0 and np.isfinite(pa) and np.isfinite(pd)
            ok[c, j] = good and abs(det) > 1e-9 * (ci * gj + cj * gi)
    for j in range(n_singles):
        for c in range(3):
            pa = z[c, ks[j]] / C[c, ks[j]]
            Pa[c, n_pairs + j] = pa
            ok[c, n_pairs + j] = pa >= 0 and np.isfinite(pa)
    return Pa, Pd, ok


@njit(cache=True, error_model="numpy")
def relight(a, d, PA, PD, out):
    """``out[j] = a[j]·PA[j mod T] + d[j]·PD[j mod T]`` over the flat ``(3N,)`` texel channels
    (:func:`ibl_dr.lighting.relight.relight`); ``PA``, ``PD`` ``(T,)``: ``Pa``, ``Pd`` tiled ``T/3``
    times. ``a``, ``d`` float32, products and ``out`` float64.

    The inner loop runs over one tile with a runtime trip count, so LLVM vectorises it (4 lanes)
    instead of unrolling it into scalar code (its cost against a copy: ``docs/PERFRAME.md`` §2)."""
    n = out.shape[0]
    T = PA.shape[0]
    nb = n // T
    for b in range(nb):
        o = b * T
        for t in range(T):
            out[o + t] = np.float64(a[o + t]) * PA[t] + np.float64(d[o + t]) * PD[t]
    o = nb * T
    for t in range(n - o):
        out[o + t] = np.float64(a[o + t]) * PA[t] + np.float64(d[o + t]) * PD[t]


@njit(cache=True, error_model="numpy")
def footprint_mean(X, pixels, weights, groups, out):
    """``out[j] = Σ_t weights[g, t]·X[pixels[g, t]]`` for ``g = groups[j]``: the per-footprint
    mean radiance of :meth:`ibl_dr.perframe.samples.FootprintGroups.mean` (``X`` ``(H·W, 3)``,
    padding at weight 0 skipped). Independent loads per group: ~3× faster than numpy's ``take`` on a
    frame that is not in cache (a new camera frame never is)."""
    for j in range(groups.shape[0]):
        g = groups[j]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for t in range(pixels.shape[1]):
            wt = weights[g, t]
            if wt != 0.0:
                p = pixels[g, t]
                s0 += wt * X[p, 0]
                s1 += wt * X[p, 1]
                s2 += wt * X[p, 2]
        out[j, 0] = s0
        out[j, 1] = s1
        out[j, 2] = s2


@njit(cache=True, error_model="numpy")
def composite_over(layer, B, out):
    """``out = rgb·(B + α·(1 − B))`` ``(N, 3)`` float32 from a render ``layer`` ``(N, 4)``
    (rgb, α) and the background ``B`` ``(N, 3)`` (float32 or float64), in float64 arithmetic:
    :func:`ibl_dr.render.composite.composite` in one pass."""
    for i in range(out.shape[0]):
        a = np.float64(layer[i, 3])
        for c in range(3):
            b = np.float64(B[i, c])
            out[i, c] = np.float64(layer[i, c]) * (b + a * (1.0 - b))


@njit(cache=True, error_model="numpy")
def composite_premultiplied(P, K, B, out):
    """``out = P + K·B`` ``(N, 3)`` float32 from a resolved supersampled render's ``P``, ``K``
    ``(N, 3)`` and the background ``B`` ``(N, 3)``, in float64 arithmetic
    (:meth:`ibl_dr.render.composite.RenderResult.composite`)."""
    for i in range(out.shape[0]):
        for c in range(3):
            out[i, c] = np.float64(P[i, c]) + np.float64(K[i, c]) * np.float64(B[i, c])


@njit(cache=True, error_model="numpy")
def resolve(samples, s, P, K, layer):
    """Average each camera pixel's ``s × s`` samples of a supersampled ``(s·H, s·W, 4)`` float32
    render target (rgb, α): ``P = mean(rgb·α)``, ``K = mean(rgb·(1 − α))`` ``(H, W, 3)``, and
    ``layer`` ``(H, W, 4)``: rgb ``P/A`` where ``A = mean(α) > ½``, else ``K/(1 − A)``; α ``A``
    (:func:`ibl_dr.render.composite.resolve_supersampled`), in float64 sums. One pass over the
    samples: numpy's strided means over the block axes took ~50× longer."""
    h, w = layer.shape[0], layer.shape[1]
    inv = 1.0 / (s * s)
    for i in range(h):
        for j in range(w):
            p0 = p1 = p2 = k0 = k1 = k2 = a = 0.0
            for di in range(s):
                for dj in range(s):
                    y, x = i * s + di, j * s + dj
                    al = np.float64(samples[y, x, 3])
                    r = np.float64(samples[y, x, 0])
                    g = np.float64(samples[y, x, 1])
                    b = np.float64(samples[y, x, 2])
                    p0 += r * al
                    p1 += g * al
                    p2 += b * al
                    k0 += r * (1.0 - al)
                    k1 += g * (1.0 - al)
                    k2 += b * (1.0 - al)
                    a += al
            P[i, j, 0] = p0 * inv
            P[i, j, 1] = p1 * inv
            P[i, j, 2] = p2 * inv
            K[i, j, 0] = k0 * inv
            K[i, j, 1] = k1 * inv
            K[i, j, 2] = k2 * inv
            a *= inv
            layer[i, j, 3] = a
            if a > 0.5:
                layer[i, j, 0] = p0 * inv / a
                layer[i, j, 1] = p1 * inv / a
                layer[i, j, 2] = p2 * inv / a
            else:
                layer[i, j, 0] = k0 * inv / (1.0 - a)
                layer[i, j, 1] = k1 * inv / (1.0 - a)
                layer[i, j, 2] = k2 * inv / (1.0 - a)


@njit(cache=True, error_model="numpy")
def cluster_sums(R, C, S, NL, B, I, Pa, Pd, tau, three, lab, out):
    """``out`` ``(5, 3, G)``: per cluster ``lab[i]`` and channel, the weighted sums
    ``Σ w c², Σ w c g, Σ w g², Σ w c z, Σ w g z`` of
    :func:`ibl_dr.perframe.uncertainty.cluster_jackknife` (``z = π I/ρ``,
    ``g = s·max(n·l, 0) [+ b]``, ``w = 1/ẑ²`` for ``|z/ẑ − 1| ≤ τ``, else 0; ``R``, ``C``,
    ``B`` ``(3, n)`` the rows ``ρ``, ``c``, ``b`` and ``S``, ``NL`` ``(n,)`` the rows ``s``,
    ``n·l`` of the column pack, ``I`` ``(n, 3)``). One pass over the samples instead of a one-hot
    matrix product (:func:`ibl_dr.perframe.uncertainty.cluster_sums_numpy`)."""
    out[:] = 0.0
    for i in range(I.shape[0]):
        sun = S[i] * max(NL[i], 0.0)
        q = lab[i]
        for k in range(3):
            c = C[k, i]
            g = sun + B[k, i] if three else sun
            zh = c * Pa[k] + g * Pd[k]
            if not zh > 0:
                continue
            z = math.pi * I[i, k] / R[k, i]
            if not abs(z / zh - 1.0) <= tau[k]:
                continue
            w = 1.0 / (zh * zh)
            wc = w * c
            wg = w * g
            out[0, k, q] += wc * c
            out[1, k, q] += wc * g
            out[2, k, q] += wg * g
            out[3, k, q] += wc * z
            out[4, k, q] += wg * z


@njit(cache=True, error_model="numpy", inline="always")
def _texel(x, y, z, n, H, W):
    """Flat index ``row·W + col`` of the equirect texel nearest direction ``(x, y, z)`` of length
    ``n`` (:func:`ibl_dr.core.conventions.pixel_from_direction`, rounded half to even)."""
    u = math.atan2(x, -z) / (2.0 * math.pi)
    u = u - math.floor(u)
    v = math.acos(min(max(y / n, -1.0), 1.0)) / math.pi
    r = min(max(int(np.rint(v * (H - 1))), 0), H - 1)
    c = int(np.rint(u * W - 0.5)) % W
    return r * W + c


@njit(cache=True, error_model="numpy")
def nearest_texel(d, H, W, out):
    """``out[i]``: the flat index of the ``(H, W)`` equirect texel nearest direction ``d[i]``
    (``(N, 3)``, any non-zero length) — ``round(row)·W + round(col) mod W`` of
    :func:`ibl_dr.core.conventions.pixel_from_direction`, in one pass."""
    for i in range(d.shape[0]):
        x, y, z = d[i, 0], d[i, 1], d[i, 2]
        out[i] = _texel(x, y, z, math.sqrt(x * x + y * y + z * z), H, W)


@njit(cache=True, error_model="numpy")
def texel_of_points(p, c, far, out):
    """``out[i]``: the flat index of the texel through which the capture point ``c`` ``(3,)``
    sees point ``p[i]`` (``(N, 3)``), −1 where the point is farther than ``far`` ``(H, W)``
    (the farthest hit over that texel's footprint, 1 % + 1 cm slack) or not a finite point
    (:func:`ibl_dr.offline.transport.texel_of_points`)."""
    H, W = far.shape
    for i in range(p.shape[0]):
        x, y, z = p[i, 0] - c[0], p[i, 1] - c[1], p[i, 2] - c[2]
        n = math.sqrt(x * x + y * y + z * z)
        out[i] = -1
        if n > 0 and n < math.inf:
            t = _texel(x, y, z, n, H, W)
            if n <= far[t // W, t % W] * 1.01 + 0.01:
                out[i] = t


@njit(cache=True, error_model="numpy", inline="always")
def _srgb8_code(t, tau, start):
    """The 8-bit sRGB code of ``t`` in [0, 1] from the step table of
    :func:`ibl_dr.core.display.srgb8_steps` (``tau[k]``: the least ``t`` of code ``k``,
    ``tau[256] = inf``; ``start[j]``: the code of ``j/(len(start) − 1)``, at most one step in a
    bin): a bin lookup and one comparison, no branch."""
    k = start[int(t * (start.shape[0] - 1))]
    return k + (t >= tau[k + 1])


@njit(cache=True, error_model="numpy")
def srgb8_codes(t, tau, start, out):
    """``out[i]`` (uint8) = the 8-bit sRGB code of ``t[i]`` in [0, 1] (:func:`_srgb8_code`)."""
    for i in range(t.shape[0]):
        out[i] = _srgb8_code(t[i], tau, start)


@njit(cache=True, error_model="numpy")
def display_srgb8(rgb, exposure, white, tau, start, out):
    """``out`` (uint8, shape of ``rgb``) ``= round(255·sRGB(t))`` (half to even, as numpy) with
    ``t = x(1 + x/white²)/(1 + x)`` clipped to [0, 1], ``x = max(rgb, 0)·exposure``
    (non-finite values as 0, a tone curve overflowing to NaN as 1): the display transform of
    :func:`ibl_dr.core.display.to_display` (Reinhard et al. 2002; sRGB, IEC 61966-2-1) in one
    pass over the flat channels ``rgb`` (float32 or float64), the sRGB step by the table
    ``tau``, ``start`` (:func:`ibl_dr.core.display.srgb8_steps`), not a power per value."""
    w2 = white * white
    for i in range(rgb.shape[0]):
        a = np.float64(rgb[i])
        x = a * exposure if a > 0.0 and a < math.inf else 0.0
        t = x * (1.0 + x / w2) / (1.0 + x)
        out[i] = _srgb8_code(t if t < 1.0 else 1.0, tau, start)  # an overflow's NaN as 1
