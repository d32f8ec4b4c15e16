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


def box_corners(points: np.ndarray) -> np.ndarray:
    """The 8 corners ``(8, 3)`` of the axis-aligned box of ``points`` ``(N, 3)``."""
    lo, hi = np.min(points, axis=0), np.max(points, axis=0)
    pick = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
    return lo + pick * (hi - lo)


def shadow_hull(corners: np.ndarray, l: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Points ``(2N, 3)`` whose convex hull holds every point of the box ``lo``–``hi`` that the
    convex hull of ``corners`` ``(N, 3)`` (inside the box) shadows from a sun at ``l``: the
    corners and the corners moved ``T`` along ``−l``, ``T`` bounding how far any ray from the
    hull along ``−l`` stays in the box (per slab the farthest corner's exit, the least over the
    slabs: each slab's exit is affine in the start point, so its maximum is at a corner)."""
    d = -np.asarray(l, np.float64) / np.linalg.norm(l)
    T = np.inf
    for k in range(3):
        if abs(d[k]) > 1e-12:
            bound = hi[k] if d[k] > 0 else lo[k]
            T = min(T, float(np.max((bound - corners[:, k]) / d[k])))
    if not np.isfinite(T):
        T = float(np.linalg.norm(hi - lo))
    return np.concatenate([corners, corners + max(T, 0.0) * d])


def screen_window(points: np.ndarray, clip_from_world: np.ndarray, size: tuple[int, int],
                  w_min: float) -> tuple[int, int, int, int] | None:  # fmt: skip
    """The window ``(x, y, w, h)`` (pixels of a ``size = (width, height)`` target, GL rows
    bottom-up, one pixel of margin) holding the projection of the convex hull of ``points``
    ``(N, 3)`` (world) where it lies at ``w ≥ w_min`` in clip space (``w_min`` > 0 at most
    the near plane's: nothing nearer is drawn but the shadow volumes, and they only count in
    front of what is); the part behind is cut off at ``w = w_min`` along every segment between
    the points (the cut hull's new vertices lie on such segments). None when nothing is in
    front or the window misses the target."""
    q = np.c_[np.asarray(points, np.float64), np.ones(len(points))] @ clip_from_world.T
    front, back = q[q[:, 3] >= w_min], q[q[:, 3] < w_min]
    if not len(front):
        return None
    if len(back):
        t = (front[:, None, 3] - w_min) / (front[:, None, 3] - back[None, :, 3])
        cut = front[:, None, :] + t[..., None] * (back[None, :, :] - front[:, None, :])
        front = np.concatenate([front, cut.reshape(-1, 4)])
    ndc = front[:, :2] / front[:, 3:4]
    W, H = size
    px = (ndc + 1.0) / 2.0 * np.array([W, H])
    x0, y0 = np.maximum(np.floor(px.min(axis=0)).astype(np.int64) - 1, 0)
    x1 = min(int(np.ceil(px[:, 0].max())) + 1, W)
    y1 = min(int(np.ceil(px[:, 1].max())) + 1, H)
    if x1 <= x0 or y1 <= y0:
        return None
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


def window_union(*boxes) -> tuple[int, int, int, int] | None:
    """The least window ``(x, y, w, h)`` holding the given ones (None entries skipped)."""
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    x1, y1 = max(b[0] + b[2] for b in boxes), max(b[1] + b[3] for b in boxes)
    return x0, y0, x1 - x0, y1 - y0
