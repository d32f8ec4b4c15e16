"""One frame's input to the renderer: its lighting (:class:`Lighting`), the camera's OpenGL
projection and the sun's disc of directions.

World coordinates in metres, +Y up (docs/CONVENTIONS.md); ``l`` unit toward the sun; matrices
4×4 float64, row-major, ``a_from_b``. The projection has an infinite far plane for the shadow
volumes (Everitt & Kilgard 2002); the disc's samples follow Vogel's spiral (Vogel 1979).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr.core.conventions import SUN_RADIUS_DEG


@dataclass(frozen=True)
class Lighting:
    """The lighting of one frame: ``Pa``, ``Pd`` ``(3,)`` (irradiance, the frame's unit), ``l``
    ``(3,)`` unit toward the sun, ``coeffs`` ``(P, 9, 3)`` the probes' SH9 radiance of the
    secondary light (:class:`ibl_dr.lighting.volume.IrradianceVolume`), ``sun`` whether the direct
    term and its shadows run (False: the sun is hidden or below the horizon); ``real_shadows``,
    ``virtual_shadows``: the two sets of shadows (real casters on virtual objects; virtual
    objects on the real scene and on themselves), each skipped when False (the effect planner,
    :mod:`ibl_dr.augment.planner`, decides)."""

    Pa: np.ndarray
    Pd: np.ndarray
    l: np.ndarray
    coeffs: np.ndarray
    sun: bool = True
    real_shadows: bool = True
    virtual_shadows: bool = True


def clip_from_camera(camera, *, near: float = 0.05) -> np.ndarray:
    """OpenGL projection (4×4 float64) of a pinhole :class:`~ibl_dr.scene.spec.Camera` with its
    principal point, pixel centres as :func:`ibl_dr.offline.transport.camera_rays` (row 0 at the top
    of the image; GL window rows run bottom-up) and an **infinite** far plane (shadow volumes
    reach infinity: ``w = 0`` vertices project inside the frustum)."""
    w, h = camera.resolution
    eps = 1e-6
    P = np.zeros((4, 4))
    P[0, 0] = 2 * camera.fx / w
    P[0, 2] = 1 - 2 * camera.cx / w
    P[1, 1] = 2 * camera.fy / h
    P[1, 2] = 2 * camera.cy / h - 1
    P[2, 2] = eps - 1
    P[2, 3] = (eps - 2) * near
    P[3, 2] = -1.0
    return P


def sun_disc_directions(l: np.ndarray, n: int, radius_deg: float = SUN_RADIUS_DEG) -> np.ndarray:
    """``n`` unit directions ``(n, 3)`` spread evenly over the sun's disc of angular radius
    ``radius_deg`` about ``l`` (a Vogel spiral: equal areas, the ``i``-th at radius
    ``r·√((i + ½)/n)``, golden-angle steps); ``l`` itself for ``n = 1``."""
    B = light_basis(l)
    if n == 1:
        return B[2:3].copy()
    i = np.arange(n) + 0.5
    t = np.tan(np.radians(radius_deg)) * np.sqrt(i / n)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    d = B[2] + t[:, None] * (np.cos(phi)[:, None] * B[0] + np.sin(phi)[:, None] * B[1])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def light_basis(l: np.ndarray) -> np.ndarray:
    """Rows: two unit axes orthogonal to ``l`` and ``l`` itself (3×3)."""
    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    up = np.array([0.0, 1.0, 0.0]) if abs(l[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(up, l)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(l, u), l])
