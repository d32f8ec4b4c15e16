"""Triangle meshes from GLB/GLTF/OBJ/PLY/STL files (trimesh, ``process=False``), checked.

:func:`load_mesh` concatenates a file's scene into one :class:`trimesh.Trimesh` with its node
transforms applied and raises :class:`MeshError` (a :class:`ValueError` naming the file) for a
missing or unreadable file or one without usable triangles, including Draco-compressed glTF
without ``DracoPy`` (trimesh would return placeholder geometry). :func:`mesh_report` counts
degenerate and duplicate faces; :func:`clean_mesh` removes them on request.
"""

from __future__ import annotations

import json
import logging
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy import ndimage

log = logging.getLogger(__name__)


class MeshError(ValueError):
    """A mesh file that cannot be loaded or that holds no usable triangles."""


MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".stl")


#: A face is degenerate when twice its area is at most this times its longest edge squared
#: (i.e. its height is below 1e-12 of its longest edge), or when it repeats a vertex index.
_DEGENERATE_RTOL = 1e-12


@dataclass(frozen=True)
class MeshReport:
    """Facts about a triangle mesh, as loaded (nothing merged or removed).

    ``n_degenerate``: faces of zero area (repeated vertex index, or height below 1e-12 of the
    longest edge). ``n_duplicate``: further copies of a non-degenerate face with the same three
    vertex *positions* in any order (the first copy is not counted), so
    ``n_degenerate + n_duplicate`` is what :func:`clean_mesh` removes. ``bounds``:
    ``((xmin, ymin, zmin), (xmax, ymax, zmax))`` in the file's units, ``None`` without vertices.
    """

    n_vertices: int
    n_faces: int
    n_degenerate: int
    n_duplicate: int
    watertight: bool
    winding_consistent: bool
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None


def _degenerate_mask(mesh: trimesh.Trimesh) -> np.ndarray:
    """Boolean ``(F,)``: faces with a repeated index or (numerically) zero area."""
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros(0, dtype=bool)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
    repeated |= faces[:, 0] == faces[:, 2]
    tri = np.asarray(mesh.vertices, dtype=np.float64)[faces]
    e01, e02, e12 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], tri[:, 2] - tri[:, 1]
    double_area = np.linalg.norm(np.cross(e01, e02), axis=1)
    longest_sq = np.max([np.einsum("ij,ij->i", e, e) for e in (e01, e02, e12)], axis=0)
    return repeated | (double_area <= _DEGENERATE_RTOL * longest_sq)


def _duplicate_mask(mesh: trimesh.Trimesh, candidates: np.ndarray) -> np.ndarray:
    """Boolean ``(F,)``: among ``candidates`` faces, every repeat after a face's first copy."""
    faces = np.asarray(mesh.faces, dtype=np.int64)
    dup = np.zeros(len(faces), dtype=bool)
    index = np.flatnonzero(candidates)
    if index.size == 0:
        return dup
    _, position_id = np.unique(np.asarray(mesh.vertices), axis=0, return_inverse=True)
    keys = np.sort(position_id.reshape(-1)[faces[index]], axis=1)
    _, first = np.unique(keys, axis=0, return_index=True)
    is_repeat = np.ones(index.size, dtype=bool)
    is_repeat[first] = False
    dup[index[is_repeat]] = True
    return dup


def _bounds(mesh: trimesh.Trimesh) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    if len(mesh.vertices) == 0:
        return None
    lo, hi = np.asarray(mesh.vertices).min(axis=0), np.asarray(mesh.vertices).max(axis=0)
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)


def mesh_report(mesh: trimesh.Trimesh) -> MeshReport:
    """Count vertices, faces, degenerate and duplicate faces; watertightness; winding; bounds.

    Reads ``mesh`` only. Watertightness and winding are trimesh's (on the faces as they are, so
    unmerged seam vertices make a mesh non-watertight).
    """
    degenerate = _degenerate_mask(mesh)
    duplicate = _duplicate_mask(mesh, ~degenerate)
    has_faces = len(mesh.faces) > 0
    return MeshReport(
        n_vertices=len(mesh.vertices),
        n_faces=len(mesh.faces),
        n_degenerate=int(degenerate.sum()),
        n_duplicate=int(duplicate.sum()),
        watertight=bool(mesh.is_watertight) if has_faces else False,
        winding_consistent=bool(mesh.is_winding_consistent) if has_faces else False,
        bounds=_bounds(mesh),
    )


def clean_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict[str, int]]:
    """Remove degenerate faces, duplicate faces and unreferenced vertices.

    Returns a cleaned copy (``mesh`` is not modified) and the counts removed, with keys
    ``"degenerate_faces"``, ``"duplicate_faces"`` and ``"unreferenced_vertices"``. The first
    copy of each duplicate face is kept. Vertices are not merged. Counts are logged (INFO).
    """
    degenerate = _degenerate_mask(mesh)
    duplicate = _duplicate_mask(mesh, ~degenerate)
    cleaned = mesh.copy()
    cleaned.update_faces(~(degenerate | duplicate))
    n_before = len(cleaned.vertices)
    cleaned.remove_unreferenced_vertices()
    removed = {
        "degenerate_faces": int(degenerate.sum()),
        "duplicate_faces": int(duplicate.sum()),
        "unreferenced_vertices": n_before - len(cleaned.vertices),
    }
    if any(removed.values()):
        log.info(
            "clean_mesh: removed %(degenerate_faces)d degenerate faces, %(duplicate_faces)d "
            "duplicate faces, %(unreferenced_vertices)d unreferenced vertices",
            removed,
        )
    return cleaned, removed


def _gltf_uses_draco(path: Path) -> bool | None:
    """Whether a .glb/.gltf declares KHR_draco_mesh_compression; ``None`` if unknown."""
    try:
        if path.suffix.lower() == ".gltf":
            doc = json.loads(path.read_text(encoding="utf-8"))
        else:
            with open(path, "rb") as fh:
                magic, _, _, chunk_len, chunk_type = struct.unpack("<4sIII4s", fh.read(20))
                if magic != b"glTF" or chunk_type != b"JSON":
                    return None
                doc = json.loads(fh.read(chunk_len))
    except (OSError, ValueError, struct.error):
        return None
    used = set(doc.get("extensionsUsed", [])) | set(doc.get("extensionsRequired", []))
    return "KHR_draco_mesh_compression" in used


def _dracopy_importable() -> bool:
    try:
        import DracoPy  # noqa: F401
    except ImportError:
        return False
    return True


def _draco_hint(path: Path) -> str:
    """Extra explanation about DracoPy for glTF files ('' for other formats)."""
    if path.suffix.lower() not in (".glb", ".gltf"):
        return ""
    uses = _gltf_uses_draco(path)
    have = _dracopy_importable()
    state = "DracoPy is installed" if have else "DracoPy is NOT importable"
    if uses:
        what = "the file is Draco-compressed (KHR_draco_mesh_compression)"
    elif uses is None:
        what = "the file may be Draco-compressed"
    else:
        return "; the file declares no Draco compression, so a missing DracoPy is not the cause"
    return (
        f"; {what} and {state} — without DracoPy, trimesh decodes Draco meshes to empty or "
        "all-zero placeholder geometry with only a log warning (pip install DracoPy)"
    )


def _as_trimesh(loaded: Any, path: Path) -> trimesh.Trimesh:
    """What trimesh.load returned, as one Trimesh (scene concatenated with transforms)."""
    if isinstance(loaded, trimesh.Scene):
        if len(loaded.geometry) == 0:
            raise MeshError(f"{path}: the file contains no geometry{_draco_hint(path)}")
        loaded = (
            loaded.to_geometry()
            if hasattr(loaded, "to_geometry")
            else loaded.dump(concatenate=True)
        )
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: not a triangle mesh (trimesh gave {type(loaded).__name__})")
    return loaded


def _check_geometry(mesh: trimesh.Trimesh, path: Path) -> None:
    """Refuse meshes without vertices/faces, with non-finite vertices, or all-degenerate."""
    n_v, n_f = len(mesh.vertices), len(mesh.faces)
    if n_v == 0 or n_f == 0:
        raise MeshError(f"{path}: decoded to {n_v} vertices and {n_f} faces{_draco_hint(path)}")
    if not np.isfinite(np.asarray(mesh.vertices)).all():
        raise MeshError(f"{path}: vertex positions contain NaN/inf")
    if _degenerate_mask(mesh).all():
        raise MeshError(
            f"{path}: all {n_f} faces are degenerate (zero area; e.g. placeholder geometry with "
            f"every vertex at one point){_draco_hint(path)}"
        )


def load_mesh(path: str | os.PathLike[str]) -> trimesh.Trimesh:
    """Load a GLB/GLTF/OBJ/PLY/STL file as one triangle mesh, unprocessed.

    Loaded with ``process=False``: vertices are not merged and no face is dropped (inspect with
    :func:`mesh_report`, remove with :func:`clean_mesh`). A scene's meshes are concatenated into
    one :class:`trimesh.Trimesh` with their node transforms applied; positions in the file's
    units (glTF: metres). Vertices ``(N, 3)`` float64, faces ``(F, 3)`` int64.

    Raises :class:`MeshError` naming the file if it is missing, has an unsupported suffix, fails
    to load, or yields no vertices, no faces, non-finite vertices or only degenerate faces (the
    message mentions DracoPy for .glb/.gltf).
    """
    p = Path(path)
    if not p.is_file():
        raise MeshError(f"{p}: no such file")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{p}: unsupported mesh format {p.suffix!r}; expected {MESH_SUFFIXES}")
    try:
        loaded = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:
        raise MeshError(f"{p}: trimesh failed to load it ({type(exc).__name__}: {exc})") from exc
    mesh = _as_trimesh(loaded, p)
    _check_geometry(mesh, p)
    return mesh


@dataclass(frozen=True)
class MeshMaterial:
    """A mesh file's diffuse colour as glTF 2.0 defines it (Khronos 2017, §3.9.2): ``ρ(x) =
    factor · texture(uv(x)) · vertex_color(x)``. ``factor`` (3,) linear RGB (glTF
    ``baseColorFactor``; an OBJ's ``Kd``); ``texture`` ``(h, w, 3)`` float32 *linear* (the
    sRGB-encoded ``baseColorTexture`` decoded, IEC 61966-2-1), row 0 at v = 1, or None; ``uv``
    ``(V, 2)`` (v up) with it; ``vertex_color`` ``(V, 3)`` linear (glTF ``COLOR_0``) or None.
    Alpha is ignored (the objects are opaque)."""

    factor: tuple[float, float, float]
    texture: np.ndarray | None = None
    uv: np.ndarray | None = None
    vertex_color: np.ndarray | None = None

    @property
    def varies(self) -> bool:
        """Whether ``ρ`` varies over the surface (a texture or vertex colours)."""
        return self.texture is not None or self.vertex_color is not None


def _srgb_decode(a: np.ndarray) -> np.ndarray:
    import colour

    return colour.cctf_decoding(np.asarray(a, np.float64), function="sRGB").astype(np.float32)


def mesh_material(mesh: trimesh.Trimesh, path: str | os.PathLike[str] = "") -> MeshMaterial | None:
    """The :class:`MeshMaterial` of a loaded mesh, or None when its file gives no colour."""
    vis = mesh.visual
    if getattr(vis, "kind", None) == "vertex":
        vc = np.asarray(vis.vertex_colors, np.float64)[:, :3] / 255.0
        return MeshMaterial((1.0, 1.0, 1.0), vertex_color=vc.astype(np.float32))
    mat = getattr(vis, "material", None)
    if mat is None:
        return None
    img = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    fac = getattr(mat, "baseColorFactor", None)
    if fac is None:
        fac = getattr(mat, "diffuse", None)
    factor = (
        (1.0, 1.0, 1.0) if fac is None else tuple(float(x) / 255.0 for x in np.asarray(fac)[:3])
    )
    uv = getattr(vis, "uv", None)
    if img is None:
        return MeshMaterial(factor) if fac is not None else None
    if uv is None or len(uv) != len(mesh.vertices):
        raise MeshError(f"{path}: a base-colour texture without per-vertex UVs")
    tex = _srgb_decode(np.asarray(img.convert("RGB"), np.float64) / 255.0)
    return MeshMaterial(factor, texture=tex, uv=np.asarray(uv, np.float64))


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup ``(N, 3)`` of a texture (row 0 at v = 1) at ``uv`` ``(N, 2)``, repeating
    (texel centres at ``(j + ½)/w``, as OpenGL's ``GL_LINEAR`` with ``GL_REPEAT``)."""
    h, w = texture.shape[:2]
    rows = (1.0 - np.asarray(uv[:, 1], np.float64)) * h - 0.5
    cols = np.asarray(uv[:, 0], np.float64) * w - 0.5
    return np.stack([ndimage.map_coordinates(texture[..., c], [rows, cols], order=1,
                                             mode="grid-wrap") for c in range(3)], -1)  # fmt: skip


def vertex_albedo(mat: MeshMaterial, n_vertices: int) -> np.ndarray:
    """``ρ`` ``(V, 3)`` of a material at its mesh's vertices."""
    rho = np.broadcast_to(np.asarray(mat.factor, np.float64), (n_vertices, 3)).copy()
    if mat.texture is not None:
        rho *= sample_texture(mat.texture, mat.uv)
    if mat.vertex_color is not None:
        rho *= mat.vertex_color
    return rho
