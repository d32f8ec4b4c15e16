"""The channel-first column pack of the per-frame estimate's model inputs.

A per-frame caller (:class:`ibl_dr.perframe.estimator.FrameEstimator`) keeps the inputs of every
candidate sample in one float64 array ``X`` ``(17, K)``, one row per channel of each input, so a
frame gathers its drawn samples with one ``take`` and the estimate reads rows, not columns
(:func:`ibl_dr.perframe.estimate.estimate_packed`). The rows (:data:`PACK`): albedo ``ρ`` 0:3,
sky weight ``c`` 3:6, sun visibility ``s`` 6, ``n·l`` 7, sun-bounce basis ``b`` 8:11, the
variances of ``c`` 11:14 and of ``b`` 14:17 (Monte Carlo ``SE²``; 0 where not path-traced).
Symbols and units: docs/CONVENTIONS.md (Jensen, Andersen & Madsen 2006).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["PACK", "PACK_ROWS", "PackRows", "columns_of", "pack_columns"]


class PackRows(NamedTuple):
    """Named rows of the pack ``X`` ``(n, K)`` (immutable): ``X[PACK.c]`` is the sky weight
    ``(3, K)``, ``X[PACK.s]`` the sun visibility ``(K,)``."""

    rho: slice = slice(0, 3)
    c: slice = slice(3, 6)
    s: int = 6
    n_dot_l: int = 7
    b: slice = slice(8, 11)
    c_var: slice = slice(11, 14)
    b_var: slice = slice(14, 17)
    n: int = 17


#: The layout of the pack.
PACK = PackRows()
#: Rows of the pack (``PACK.n``).
PACK_ROWS = PACK.n


def pack_columns(rho, c, s, n_dot_l, b=None, c_var=None, b_var=None) -> np.ndarray:
    """The pack ``(17, K)`` (C-contiguous float64) of per-sample inputs ``rho``, ``c``, ``b``,
    ``c_var``, ``b_var`` ``(K, 3)`` and ``s``, ``n_dot_l`` ``(K,)``; ``None``: zeros."""
    s = np.asarray(s)
    X = np.zeros((PACK.n, s.shape[0]))
    X[PACK.rho], X[PACK.c] = np.asarray(rho).T, np.asarray(c).T
    X[PACK.s], X[PACK.n_dot_l] = s, n_dot_l
    for rows, v in ((PACK.b, b), (PACK.c_var, c_var), (PACK.b_var, b_var)):
        if v is not None:
            X[rows] = np.asarray(v).T
    return X


def columns_of(X, *, b: bool = True, c_var: bool = False, b_var: bool = False) -> dict:
    """The arguments ``rho``, ``c``, ``s``, ``n_dot_l``, ``b``, ``c_var``, ``b_var`` of
    :func:`ibl_dr.perframe.estimate.estimate` (``(K, 3)`` views, ``(K,)`` rows) read from the
    pack ``X``; the flags say which of the optional ones to pass (else ``None``)."""
    return {
        "rho": X[PACK.rho].T,
        "c": X[PACK.c].T,
        "s": X[PACK.s],
        "n_dot_l": X[PACK.n_dot_l],
        "b": X[PACK.b].T if b else None,
        "c_var": X[PACK.c_var].T if c_var else None,
        "b_var": X[PACK.b_var].T if b_var else None,
    }
