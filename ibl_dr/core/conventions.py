"""Frames, the equirectangular mapping, units and validators — defined once, used everywhere.

See ``docs/CONVENTIONS.md`` for the prose; every statement there is implemented here and tested
in ``tests/test_conventions.py`` (against Mitsuba where Mitsuba has an opinion).

World frame
    Right-handed, metres, **+Y up, +X east, −Z north** (so +Z is south). This is the frame of
    Mitsuba's ``envmap`` emitter with an identity ``to_world``.

Directions
    Unit vectors pointing *away* from the surface, toward where light comes from; the sun vector
    ``l`` points to the sun.

Equirectangular (latitude–longitude) mapping — identical to Mitsuba 3's ``envmap`` emitter
    ``u = atan2(d.x, −d.z) / 2π`` (wrapped to [0, 1)), ``v = acos(d.y) / π``;
    ``d = (sin θ sin φ, cos θ, −sin θ cos φ)`` with ``θ = π v``, ``φ = 2π u``.
    So u = 0 looks north (−Z), u = 0.25 east (+X), u = 0.5 south (+Z), u = 0.75 west (−X);
    row 0 is the zenith. Texel positions follow Mitsuba's bilinear lookup: column ``j`` sits at
    ``u = (j + ½)/W`` (cell centres) but row ``i`` sits at ``θ = π·i/(H − 1)`` (rows 0 and H − 1
    *on* the poles, a vertex grid). Each pixel owns the latitude band half a row either side of
    its row (clamped at the poles), so the pixel solid angles sum to exactly 4π.

Transforms
    4×4 float64 matrices named ``<to>_from_<from>`` (pbrt style): ``world_from_camera`` maps
    camera coordinates to world. Cameras look down −Z with +Y up and +X right (OpenGL / pyrender).
"""

from __future__ import annotations

import numpy as np

#: World axes (unit vectors, float64).
UP = np.array([0.0, 1.0, 0.0])
EAST = np.array([1.0, 0.0, 0.0])
NORTH = np.array([0.0, 0.0, -1.0])

#: Camera space (OpenGL) to Mitsuba's camera space (+Z forward, +X to the image's left).
#: ``mitsuba_to_world = world_from_camera @ MITSUBA_FROM_GL_CAMERA``.
MITSUBA_FROM_GL_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])

#: Angular radius of the sun's disc (degrees): half the 0.5358° apparent diameter of Mitsuba's
#: ``sun`` / ``sunsky`` emitters. Every sun disc of the project (the references' suns, the shadow
#: rays over the disc, the real-time renderer's soft shadows) uses this one value.
SUN_RADIUS_DEG = 0.5358 / 2


# --------------------------------------------------------------------------- equirect mapping


def direction_from_uv(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unit direction for equirect coordinates (Mitsuba's ``envmap`` convention).

    ``u, v``: arrays of the same shape ``S`` in [0, 1]. Returns ``S + (3,)`` float64."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    theta = np.pi * v
    phi = 2.0 * np.pi * u
    st = np.sin(theta)
    return np.stack([st * np.sin(phi), np.cos(theta), -st * np.cos(phi)], axis=-1)


def uv_from_direction(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`direction_from_uv`. ``d``: ``S + (3,)`` (need not be unit length).

    Returns ``(u, v)`` each of shape ``S``, ``u`` in [0, 1), ``v`` in [0, 1]."""
    d = _as_directions(d, "d")
    n = np.linalg.norm(d, axis=-1)
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * np.pi)
    u = u - np.floor(u)
    v = np.arccos(np.clip(d[..., 1] / n, -1.0, 1.0)) / np.pi
    return u, v


def check_equirect_shape(height: int, width: int, *, name: str = "env map") -> None:
    """Raise ``ValueError`` unless (height, width) is a 2:1 equirect map of at least 4×2."""
    if height < 2 or width < 4 or width != 2 * height:
        raise ValueError(
            f"{name}: shape (H, W) = ({height}, {width}) is not an equirectangular map "
            "(need W = 2·H, H ≥ 2)"
        )


def pixel_uv(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel positions ``(u, v)`` of an ``(H, W)`` equirect map, each ``(H, W)`` float64.

    ``u = (j + ½)/W``, ``v = i/(H − 1)`` — where Mitsuba's ``envmap`` evaluates texel (i, j)
    exactly (no interpolation)."""
    check_equirect_shape(height, width)
    u = (np.arange(width) + 0.5) / width
    v = np.arange(height) / (height - 1)
    return np.broadcast_to(u[None, :], (height, width)), np.broadcast_to(
        v[:, None], (height, width)
    )


def pixel_directions(height: int, width: int) -> np.ndarray:
    """World direction of every texel, ``(H, W, 3)`` float64, unit length."""
    u, v = pixel_uv(height, width)
    return direction_from_uv(u, v)


def pixel_from_direction(d: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Fractional texel coordinates ``(row, col)`` of directions ``S + (3,)``.

    Integer values land on texel positions: ``col = u·W − ½`` (wrapped to [−½, W − ½)),
    ``row = v·(H − 1)``."""
    check_equirect_shape(height, width)
    u, v = uv_from_direction(d)
    col = u * width - 0.5
    return v * (height - 1), col


def row_theta_bounds(height: int) -> tuple[np.ndarray, np.ndarray]:
    """Polar-angle band ``[θ_lo, θ_hi]`` (radians) owned by each row, each ``(H,)``."""
    if height < 2:
        raise ValueError(f"equirect height must be ≥ 2, got {height}")
    step = np.pi / (height - 1)
    i = np.arange(height)
    lo = np.clip((i - 0.5) * step, 0.0, np.pi)
    hi = np.clip((i + 0.5) * step, 0.0, np.pi)
    return lo, hi


def pixel_solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle (sr) of every texel, ``(H, W)`` float64; sums to 4π to rounding.

    ``ΔΩ_i = (2π/W)·(cos θ_lo − cos θ_hi)`` over the row's band (:func:`row_theta_bounds`)."""
    check_equirect_shape(height, width)
    lo, hi = row_theta_bounds(height)
    per_row = (2.0 * np.pi / width) * (np.cos(lo) - np.cos(hi))
    return np.broadcast_to(per_row[:, None], (height, width)).copy()


# --------------------------------------------------------------------------- transforms


def look_at(eye, target, up=UP) -> np.ndarray:
    """``world_from_camera`` (4×4 float64) of a camera at ``eye`` looking at ``target``.

    Camera space is OpenGL's: looks down −Z, +Y up, +X right. Raises ``ValueError`` when eye and
    target coincide or ``up`` is parallel to the view direction."""
    eye = _as_vec3(eye, "eye")
    target = _as_vec3(target, "target")
    up = _as_vec3(up, "up")
    forward = target - eye
    if np.linalg.norm(forward) < 1e-12:
        raise ValueError(f"look_at: eye {eye.tolist()} and target coincide")
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError(f"look_at: up {up.tolist()} is parallel to the view direction")
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -forward, eye
    return m


def check_rigid(m: np.ndarray, *, name: str = "transform", tol: float = 1e-6) -> np.ndarray:
    """Validate a 4×4 rigid transform (rotation + translation, last row 0 0 0 1).

    Returns it as float64; raises ``ValueError`` naming ``name`` and what is wrong."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4×4 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name}: contains NaN or inf")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=tol):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=tol) or np.linalg.det(r) < 0:
        raise ValueError(f"{name}: upper 3×3 is not a rotation (orthonormal, det +1)")
    return m


def invert_rigid(m: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (exact: transpose of the rotation)."""
    out = np.eye(4)
    r = m[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ m[:3, 3]
    return out


# --------------------------------------------------------------------------- validators


def check_image(img: np.ndarray, *, name: str, channels: int | None = 3) -> np.ndarray:
    """Validate a radiance image ``(H, W, C)``: finite, C as given. Returns float32 view/copy.

    Never clips or rescales; raises ``ValueError`` naming ``name``, the shape and the count of
    non-finite values."""
    a = np.asarray(img)
    if a.ndim != 3 or (channels is not None and a.shape[2] != channels):
        want = f"(H, W, {channels})" if channels is not None else "(H, W, C)"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name}: image has zero size {a.shape}")
    a = a.astype(np.float32, copy=False)
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} non-finite values (NaN/inf)")
    return a


def _as_vec3(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {np.asarray(x).tolist()!r}")
    return a


def _as_directions(d, name: str) -> np.ndarray:
    a = np.asarray(d, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), got {a.shape}")
    return a
