"""Triangle meshes for the real-scene model: primitives (box, quad, cylinder) with texture
coordinates in metres, and poses.

A :class:`TriangleMesh` holds ``vertices`` ``(V, 3)`` float64 (m, world), ``faces`` ``(F, 3)``
int64 (counter-clockwise seen from outside), ``uv`` ``(V, 2)`` float64 and ``normals`` ``(V, 3)``
(unit, outward). Primitive faces are flat-shaded (vertices not shared across faces) and their
``uv`` is the position along the face's tangent axes divided by the texture's size in metres, so a
texture repeats every ``texture_size_m`` whatever the face's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TriangleMesh:
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    normals: np.ndarray | None = None

    def __post_init__(self):
        v, f = np.asarray(self.vertices), np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces: expected shape (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"faces index vertices outside [0, {len(v)})")
        for name in ("uv", "normals"):
            a = getattr(self, name)
            want = 2 if name == "uv" else 3
            if a is not None and np.asarray(a).shape != (len(v), want):
                raise ValueError(f"{name}: expected shape ({len(v)}, {want}), got {np.shape(a)}")

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def transformed(self, world_from_object: np.ndarray) -> TriangleMesh:
        """This mesh under a 4×4 similarity transform (normals by the inverse transpose)."""
        m = np.asarray(world_from_object, dtype=np.float64)
        v = self.vertices @ m[:3, :3].T + m[:3, 3]
        n = None
        if self.normals is not None:
            n = self.normals @ np.linalg.inv(m[:3, :3])
            length = np.linalg.norm(n, axis=1, keepdims=True)
            n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
        faces = self.faces if np.linalg.det(m[:3, :3]) > 0 else self.faces[:, ::-1]
        return TriangleMesh(v, faces.copy(), self.uv, n)

    def face_areas(self) -> np.ndarray:
        """``(F,)`` triangle areas in m²."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def concatenate(meshes: list[TriangleMesh]) -> TriangleMesh:
    """One mesh from several (uv / normals kept only if every part has them)."""
    if not meshes:
        raise ValueError("concatenate: no meshes")
    offs = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    v = np.concatenate([m.vertices for m in meshes])
    f = np.concatenate([m.faces + o for m, o in zip(meshes, offs, strict=True)])
    uv = None if any(m.uv is None for m in meshes) else np.concatenate([m.uv for m in meshes])
    n = None
    if not any(m.normals is None for m in meshes):
        n = np.concatenate([m.normals for m in meshes])
    return TriangleMesh(v, f, uv, n)


def rotation_from_euler_deg(rotation_deg) -> np.ndarray:
    """3×3 rotation for Euler angles ``[rx, ry, rz]`` in degrees, applied x first, then y, then
    z (``R = Rz·Ry·Rx``), about the world axes."""
    rx, ry, rz = np.radians(np.asarray(rotation_deg, dtype=np.float64))
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def pose_matrix(translation_m=(0, 0, 0), rotation_deg=(0, 0, 0), scale=1.0) -> np.ndarray:
    """4×4 ``world_from_object``: scale, then rotate (:func:`rotation_from_euler_deg`), then
    translate (m)."""
    m = np.eye(4)
    m[:3, :3] = rotation_from_euler_deg(rotation_deg) * float(scale)
    m[:3, 3] = np.asarray(translation_m, dtype=np.float64)
    return m


def _quad_faces(corners: np.ndarray, normal: np.ndarray, tex_size) -> TriangleMesh:
    """Two triangles for 4 corners (counter-clockwise seen from the ``normal`` side)."""
    t = corners[1] - corners[0]
    t /= np.linalg.norm(t)
    b = np.cross(normal, t)
    uv = np.stack([corners @ t / tex_size[0], corners @ b / tex_size[1]], axis=1)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    return TriangleMesh(corners.copy(), faces, uv, np.repeat(normal[None], 4, axis=0))


def quad(center_m, size_m, *, normal=(0, 1, 0), yaw_deg: float = 0.0, tex_size_m=(1, 1)):
    """A rectangle of ``size_m = [w, h]`` centred at ``center_m`` facing ``normal``.

    Horizontal quads (normal ±Y) span w along east (+X) and h along n × east, turned by
    ``yaw_deg`` about +Y; other quads span w horizontally and h along the upward direction in
    their plane."""
    c = np.asarray(center_m, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    w, h = (float(x) for x in size_m)
    yaw = np.radians(yaw_deg)
    if abs(n[1]) > 0.999:
        a = np.array([np.cos(yaw), 0.0, -np.sin(yaw)])
        b = np.cross(n, a)
    else:
        a = np.cross(np.array([0.0, 1.0, 0.0]), n)
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
    corners = np.array(
        [
            c - a * w / 2 - b * h / 2,
            c + a * w / 2 - b * h / 2,
            c + a * w / 2 + b * h / 2,
            c - a * w / 2 + b * h / 2,
        ]
    )
    # make counter-clockwise about n
    if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), n) < 0:
        corners = corners[::-1].copy()
    return _quad_faces(corners, n, tex_size_m)


def box(center_m, size_m, *, yaw_deg: float = 0.0, tex_size_m=(1, 1), bottom: bool = True):
    """An axis-aligned (then yawed about +Y) box, outward normals, 6 flat faces (5 without the
    ``bottom``, for boxes standing on the ground)."""
    c = np.asarray(center_m, dtype=np.float64)
    sx, sy, sz = (float(x) for x in size_m)
    faces = []
    for axis, sign in [(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]:
        if axis == 1 and sign == -1 and not bottom:
            continue
        n = np.zeros(3)
        n[axis] = sign
        half = np.array([sx, sy, sz]) / 2
        fc = n * half
        size = [s for k, s in enumerate((sx, sy, sz)) if k != axis]
        if axis == 0:
            size = [sz, sy]
        elif axis == 2:
            size = [sx, sy]
        faces.append(quad(fc, size, normal=n, tex_size_m=tex_size_m))
    m = concatenate(faces)
    R = rotation_from_euler_deg([0, yaw_deg, 0])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = R, c
    moved = m.transformed(pose)
    # keep texture coordinates in world metres after the yaw (uv is pose-invariant here)
    return moved


def cylinder(
    base_center_m,
    radius_m: float,
    height_m: float,
    *,
    segments: int = 24,
    caps: bool = True,
    tex_size_m=(1, 1),
) -> TriangleMesh:
    """A vertical cylinder standing on ``base_center_m``: smooth side normals, flat caps."""
    if segments < 3:
        raise ValueError(f"cylinder: segments must be ≥ 3, got {segments}")
    c = np.asarray(base_center_m, dtype=np.float64)
    k = np.arange(segments + 1)
    phi = 2 * np.pi * k / segments
    ring = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], axis=1)
    bottom = c + radius_m * ring
    top = bottom + np.array([0.0, height_m, 0.0])
    v = np.concatenate([bottom, top])
    n = np.concatenate([ring, ring])
    arc = phi * radius_m
    uv = np.concatenate(
        [np.stack([arc, np.zeros_like(arc)], 1), np.stack([arc, np.full_like(arc, height_m)], 1)]
    ) / np.asarray(tex_size_m, dtype=np.float64)
    s = segments + 1
    f = []
    for i in range(segments):
        f += [[i, i + 1, s + i + 1], [i, s + i + 1, s + i]]
    parts = [TriangleMesh(v, np.array(f), uv, n)]
    if caps:
        for y, sign in ((height_m, 1.0), (0.0, -1.0)):
            ctr = c + np.array([0.0, y, 0.0])
            rim = ctr + radius_m * ring[:-1]
            cv = np.concatenate([ctr[None], rim])
            cf = np.array([[0, 1 + i, 1 + (i + 1) % segments] for i in range(segments)])
            if sign < 0:
                cf = cf[:, ::-1]
            cuv = np.stack([cv[:, 0], cv[:, 2]], 1) / np.asarray(tex_size_m, dtype=np.float64)
            cn = np.repeat(np.array([[0.0, sign, 0.0]]), len(cv), axis=0)
            parts.append(TriangleMesh(cv, cf.copy(), cuv, cn))
    return concatenate(parts)
