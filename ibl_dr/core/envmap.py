"""Equirect environment maps: irradiance by quadrature and real order-2 spherical harmonics.

Radiance ``L`` is an ``(H, W, 3)`` float array in W·m⁻²·sr⁻¹ (linear Rec.709 RGB) laid out by
:mod:`ibl_dr.core.conventions`. Irradiance ``E`` is in W·m⁻².

Irradiance on a surface with unit normal ``n`` (Ramamoorthi & Hanrahan 2001, eq. 1):
``E(n) = ∫ L(ω) max(n·ω, 0) dω ≈ Σ_p L_p · max(n·ω_p, 0) · ΔΩ_p`` with the texel directions and
solid angles of :func:`ibl_dr.core.conventions.pixel_directions` / ``pixel_solid_angles``.

SH: real, order 2 (9 coefficients), the graphics sign convention (no Condon–Shortley phase,
unlike ``drjit.sh_eval``), with the constants of Ramamoorthi & Hanrahan (2001), "An Efficient
Representation for Irradiance Environment Maps", SIGGRAPH, eq. 3, evaluated on the world
coordinates ``(x, y, z)`` of a direction as they are (world +Y is up; no re-labelling to z-up).
Coefficients are ``(…, 9, 3)``; the band order is ``(0,0) (1,−1) (1,0) (1,1) (2,−2) (2,−1) (2,0)
(2,1) (2,2)``.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from ibl_dr.core.conventions import (
    check_equirect_shape,
    pixel_directions,
    pixel_solid_angles,
    row_theta_bounds,
)

#: The real SH9 basis as constant × polynomial, ``Y_k(d) = SH9_C[k] · p_k(x, y, z)`` in the band
#: order, with ``p = (1, y, z, x, xy, yz, 3z² − 1, xz, x² − y²)`` (R&H 2001, eq. 3; they print
#: the constants to 6 digits: 0.282095, 0.488603, 1.092548, 0.315392, 0.546274). The one
#: definition: :func:`sh9_basis` and the renderer's probe textures (whose shader evaluates the
#: polynomials ``p``, the constants folded into the uploaded coefficients) both use it.
SH9_C = np.array(
    [0.5 / np.sqrt(np.pi)]
    + [np.sqrt(3 / (4 * np.pi))] * 3
    + [0.5 * np.sqrt(15 / np.pi)] * 2
    + [0.25 * np.sqrt(5 / np.pi), 0.5 * np.sqrt(15 / np.pi), 0.25 * np.sqrt(15 / np.pi)]
)
#: The constant real SH basis function ``Y_00 = 1/(2√π)``.
SH_Y00 = SH9_C[0]
#: Convolution of a clamped cosine with band l (R&H 2001, eq. 8): Â_0 = π, Â_1 = 2π/3, Â_2 = π/4.
A_HAT = np.array([np.pi, 2 * np.pi / 3, 2 * np.pi / 3, 2 * np.pi / 3] + [np.pi / 4] * 5)


def check_radiance(L: np.ndarray, *, name: str = "L") -> np.ndarray:
    """Validate an equirect radiance map ``(H, W, 3)``; returns it as float64.

    Raises ``ValueError`` naming ``name`` for a wrong shape/aspect or non-finite values. Negative
    values are allowed (they are not radiance, but lossy captures hold a few: callers decide)."""
    a = np.asarray(L)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name}: expected an (H, W, 3) radiance map, got shape {a.shape}")
    check_equirect_shape(a.shape[0], a.shape[1], name=name)
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: {int((~np.isfinite(a)).sum())} non-finite values")
    return a


def irradiance(L: np.ndarray, normals: np.ndarray, *, chunk: int = 256) -> np.ndarray:
    """Irradiance ``E(n)`` (W·m⁻², ``(N, 3)``) of env map ``L`` ``(H, W, 3)`` at normals
    ``(N, 3)``.

    Direct quadrature over all texels (O(N·H·W)); use :func:`sh9_irradiance` for many normals."""
    L = check_radiance(L)
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ValueError(f"normals: expected shape (N, 3), got {n.shape}")
    H, W, _ = L.shape
    d = pixel_directions(H, W).reshape(-1, 3)
    LdO = (L * pixel_solid_angles(H, W)[..., None]).reshape(-1, 3)
    out = np.empty((n.shape[0], 3))
    for s in range(0, n.shape[0], chunk):
        cos = np.maximum(n[s : s + chunk] @ d.T, 0.0)
        out[s : s + chunk] = cos @ LdO
    return out


def sh9_basis(d: np.ndarray) -> np.ndarray:
    """Real SH basis up to l = 2 at unit directions ``d`` ``S + (3,)`` → ``S + (9,)`` float64."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    C = SH9_C
    return np.stack(
        [
            np.full_like(x, C[0]),
            C[1] * y,
            C[2] * z,
            C[3] * x,
            C[4] * x * y,
            C[5] * y * z,
            C[6] * (3 * z * z - 1),
            C[7] * x * z,
            C[8] * (x * x - y * y),
        ],
        axis=-1,
    )


def sh9_project(L: np.ndarray) -> np.ndarray:
    """SH coefficients ``L_lm`` ``(9, 3)`` of radiance map ``L`` ``(H, W, 3)``: ``Σ L Y ΔΩ``."""
    L = check_radiance(L)
    H, W, _ = L.shape
    Y = sh9_basis(pixel_directions(H, W)) * pixel_solid_angles(H, W)[..., None]
    return np.einsum("hwk,hwc->kc", Y, L)


def sh9_irradiance(coeffs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Irradiance ``E(n) = Σ Â_l L_lm Y_lm(n)`` (R&H 2001, eq. 7) from ``(…, 9, 3)`` coefficients
    at normals ``(…, 3)`` (broadcast) → ``(…, 3)`` W·m⁻²."""
    c = np.asarray(coeffs, dtype=np.float64)
    if c.shape[-2:] != (9, 3):
        raise ValueError(f"coeffs: expected shape (..., 9, 3), got {c.shape}")
    Y = sh9_basis(normals) * A_HAT
    return np.einsum("...k,...kc->...c", Y, c)


def rotate_azimuth(L: np.ndarray, degrees: float) -> np.ndarray:
    """``L`` ``(H, W, C)`` rotated about the zenith so that what was at azimuth ``φ`` is at
    ``φ + degrees`` (clockwise from north, seen from above): a periodic shift of the columns,
    linear between columns for a fractional shift."""
    W = L.shape[1]
    shift = (float(degrees) / 360.0) * W
    k = int(np.floor(shift))
    f = shift - k
    a = np.roll(L, k, axis=1)
    return a if f == 0 else (1 - f) * a + f * np.roll(a, 1, axis=1)


def _overlap(in_edges: np.ndarray, out_edges: np.ndarray, measure) -> sparse.coo_matrix:
    """``(n_out, n_in)`` overlaps (``measure(a, b)``: the size of ``[a, b]``) of the cells of two
    partitions of one interval, given as monotone edge arrays with equal ends."""
    cuts = np.union1d(in_edges, out_edges)
    a, b = cuts[:-1], cuts[1:]
    mid = 0.5 * (a + b)
    i = np.clip(np.searchsorted(in_edges, mid) - 1, 0, len(in_edges) - 2)
    k = np.clip(np.searchsorted(out_edges, mid) - 1, 0, len(out_edges) - 2)
    w = measure(a, b)
    n_out, n_in = len(out_edges) - 1, len(in_edges) - 1
    return sparse.coo_matrix((w, (k, i)), shape=(n_out, n_in))


def _row_matrix(H_in: int, H_out: int) -> sparse.csr_matrix:
    """Rows: overlap of the latitude bands in solid angle (``cos θ_lo − cos θ_hi``)."""

    def edges(H):
        lo, hi = row_theta_bounds(H)
        return np.append(lo, hi[-1])

    M = _overlap(edges(H_in), edges(H_out), lambda a, b: np.cos(a) - np.cos(b)).tocsr()
    return sparse.diags(1.0 / np.asarray(M.sum(axis=1)).ravel()) @ M


def _column_matrix(W_in: int, W_out: int, north_deg: float) -> sparse.csr_matrix:
    """Columns: overlap in azimuth of the file's columns, turned by ``north_deg``, with the
    world's (periodic: a column may wrap past u = 1)."""
    s = (float(north_deg) / 360.0) % 1.0
    in_edges = s + np.arange(W_in + 1) / W_in
    k = np.arange(int(np.floor(s * W_out)), int(np.ceil((1 + s) * W_out)) + 1)
    out_edges = np.clip(k / W_out, s, 1 + s)
    M = _overlap(in_edges, out_edges, lambda a, b: b - a)
    return sparse.csr_matrix((M.data * W_out, (k[M.row] % W_out, M.col)), shape=(W_out, W_in))


def resample_equirect(
    L: np.ndarray, size: tuple[int, int], *, north_deg: float = 0.0, rows_per_chunk: int = 512
) -> np.ndarray:
    """``L`` ``(H, W, C)`` (a file's equirect map, its column u = 0 looking at azimuth
    ``north_deg``, clockwise from north) as the world-frame map of ``size = (W', H')``: each
    output texel the solid-angle-weighted mean of the input over its cell (area averaging, exact
    cell overlaps in ``cos θ`` and azimuth), so the map's flux ``Σ L·ΔΩ`` is conserved exactly
    and irradiance to within the redistribution inside a cell. Same size and a whole-texel
    ``north_deg``: a column shift, exact; a fractional one mixes two neighbouring columns.
    Memory: the input plus ``(H, W', C)``, the input processed ``rows_per_chunk`` rows at a time."""
    H, W, C = L.shape
    W2, H2 = int(size[0]), int(size[1])
    check_equirect_shape(H, W)
    check_equirect_shape(H2, W2)
    Rx = _column_matrix(W, W2, north_deg)
    Ry = _row_matrix(H, H2)
    cols = np.empty((H, W2, C), np.float64)
    for r0 in range(0, H, rows_per_chunk):
        block = np.asarray(L[r0 : r0 + rows_per_chunk], np.float64)
        n = block.shape[0]
        cols[r0 : r0 + n] = (
            (Rx @ block.transpose(1, 0, 2).reshape(W, n * C)).reshape(W2, n, C).transpose(1, 0, 2)
        )
    out = (Ry @ cols.reshape(H, W2 * C)).reshape(H2, W2, C)
    return out.astype(np.float32)
