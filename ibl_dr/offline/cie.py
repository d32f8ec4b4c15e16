"""The CIE standard general sky (CIE S 011/E:2003; ISO 15469): relative luminance and a sky map
of a given horizontal irradiance."""

from __future__ import annotations

import numpy as np

from ibl_dr.core.conventions import pixel_directions
from ibl_dr.offline.sky import horizontal_sky_irradiance

#: Resolution of the CIE sky's ``envmap`` (rows; width 2×): the distribution is smooth (its
#: narrowest feature, the circumsolar indicatrix of type 15, falls off over ~20°).
CIE_HEIGHT = 128


# CIE S 011/E:2003, Table 1: gradation groups (a, b) and indicatrix groups (c, d, e), and the
# 15 standard skies as (gradation, indicatrix) group pairs.
_GRADATION = {1: (4.0, -0.70), 2: (1.1, -0.8), 3: (0.0, -1.0), 4: (-1.0, -0.55),
              5: (-1.0, -0.32), 6: (-1.0, -0.15)}  # fmt: skip


_INDICATRIX = {1: (0.0, -1.0, 0.0), 2: (2.0, -1.5, 0.15), 3: (5.0, -2.5, 0.30),
               4: (10.0, -3.0, 0.45), 5: (16.0, -3.0, 0.30), 6: (24.0, -2.8, 0.15)}  # fmt: skip


CIE_TYPES = {1: (1, 1), 2: (1, 2), 3: (2, 1), 4: (2, 2), 5: (3, 1), 6: (3, 2), 7: (3, 3),
             8: (3, 4), 9: (4, 2), 10: (4, 3), 11: (4, 4), 12: (5, 4), 13: (5, 5), 14: (6, 5),
             15: (6, 6)}  # fmt: skip


def cie_relative_luminance(d: np.ndarray, l, sky_type: int) -> np.ndarray:
    """CIE standard general sky: luminance of the directions ``d`` ``(…, 3)`` relative to the
    zenith's, ``L(γ, Z)/L_z = f(χ)·φ(Z) / (f(Z_s)·φ(0))`` with the gradation
    ``φ(Z) = 1 + a·exp(b / cos Z)`` (``φ(π/2) = 1``) and the indicatrix
    ``f(χ) = 1 + c·(exp(d·χ) − exp(d·π/2)) + e·cos² χ``, ``χ`` the angle to the sun ``l`` and
    ``Z``, ``Z_s`` the zenith angles of the direction and the sun (CIE S 011/E:2003). Zero below
    the horizon."""
    if sky_type not in CIE_TYPES:
        raise ValueError(f"CIE sky type must be one of 1…15, got {sky_type!r}")
    g, i = CIE_TYPES[sky_type]
    a, b = _GRADATION[g]
    c, dd, e = _INDICATRIX[i]
    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    d = np.asarray(d, dtype=np.float64)
    cosZ = d[..., 1]

    def phi(cz):
        cz = np.asarray(cz, dtype=np.float64)
        out = np.ones_like(cz)
        pos = cz > 0
        out[pos] = 1 + a * np.exp(b / cz[pos])
        return out

    def f(chi):
        return 1 + c * (np.exp(dd * chi) - np.exp(dd * np.pi / 2)) + e * np.cos(chi) ** 2

    chi = np.arccos(np.clip(d @ l, -1.0, 1.0))
    Zs = np.arccos(np.clip(l[1], -1.0, 1.0))
    rel = f(chi) * phi(cosZ) / (f(Zs) * phi(1.0))
    return np.where(cosZ > 0, rel, 0.0)


def cie_sky_map(sky_type: int, l, Pa, *, height: int = CIE_HEIGHT) -> np.ndarray:
    """The CIE sky ``(height, 2·height, 3)`` coloured and scaled so that its horizontal
    irradiance is ``Pa`` (RGB)."""

    d = pixel_directions(height, 2 * height)
    rel = cie_relative_luminance(d, l, sky_type)[..., None] * np.ones(3)
    E = horizontal_sky_irradiance(rel)
    return rel * (np.asarray(Pa, dtype=np.float64) / E)
