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

from ibl_dr.core.conventions import check_equirect_shape, pixel_directions, pixel_solid_angles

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
