"""Input checks of the per-frame estimate: shapes and dtypes, invalid samples dropped and
counted by reason, the observations normalised to their median.

Per sample ``i`` and RGB channel: radiance ``I`` ≥ 0, albedo ``ρ`` ≥ ``min_albedo``, sky weight
``c`` and bounce basis ``b`` in [0, 1e6], sun visibility ``s`` ∈ [0, 1] (Jensen, Andersen &
Madsen 2006; symbols: docs/CONVENTIONS.md). The output ``D`` ``(3, 3, n)`` stacks the
irradiance observations ``z = πI/ρ``, the sky column ``c`` and the sun column
``g = s·max(n·l, 0) (+ b)``, channel-first. Nothing is repaired silently: the rules are in
docs/ESTIMATE.md, "Method of the solver", step 1.
"""

from __future__ import annotations

import numpy as np

from ibl_dr.perframe.pack import PACK, PACK_ROWS

__all__ = ["MAX_WEIGHT", "columns_valid", "normalise", "prepare", "regressor_var"]

#: Largest sky weight ``c`` or bounce basis ``b`` accepted (both are O(1) fractions).
MAX_WEIGHT = 1e6
_MAX_DYNAMIC_RANGE = 1e100
_RANGE_LABEL = "out of range (c or b outside [0, 1e6], s outside [0, 1])"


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


def _saturated_mask(saturated, n: int):
    """``saturated`` as a checked ``(n,)`` bool mask, or ``None``."""
    if saturated is None:
        return None
    sat = np.asarray(saturated)
    if sat.shape != (n,) or sat.dtype != np.bool_:
        raise ValueError(
            f"estimate: saturated must be a ({n},) bool mask, got {sat.dtype} {sat.shape}"
        )
    return sat


def prepare(I, rho, c, s, n_dot_l, b, saturated, *, min_albedo, use_sun, var=None):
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
    sat = _saturated_mask(saturated, n)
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


def regressor_var(c_var, b_var, n: int, model: str):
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


def normalise(D, direct, dropped, V=None):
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


def columns_valid(X: np.ndarray, *, min_albedo: float = 1e-3) -> bool:
    """Whether every sample of the column pack ``X`` ``(17, K)`` (:data:`PACK`) passes the
    column checks of :func:`ibl_dr.perframe.estimate.estimate` (albedo ≥ ``min_albedo``,
    ``0 < c ≤ 1e6``, ``s ∈ [0, 1]``, finite ``n·l``, ``0 ≤ b ≤ 1e6``, finite variances ≥ 0):
    then :func:`ibl_dr.perframe.estimate.estimate_packed` may skip them."""
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] != PACK_ROWS:
        raise ValueError(f"columns_valid: X must be ({PACK_ROWS}, K), got {X.shape}")
    if not np.all(np.isfinite(X)):
        return False
    R, C, S, B = X[PACK.rho], X[PACK.c], X[PACK.s], X[PACK.b]
    V = X[PACK.c_var.start : PACK.b_var.stop]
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
