"""Albedo for modelling tools: the albedo env map carried onto each surface's UV texture.

Each surface's world mesh is laid out in UV space — the model's own UVs when it has them inside
[0, 1] (a mesh file's), else a chart atlas by xatlas (Young, xatlas; primitives, whose metre-UVs
repeat, and meshes without UVs) — and rasterised there: every texel centre inside a triangle gets
its 3D point. The point takes the albedo of the env-map texel through which the capture point
sees it (:func:`ibl_dr.offline.transport.texel_of_points`, the camera maps' rule), or the
surface's mean where the capture does not see it (``seen`` false); charts are padded by
:data:`GUTTER` texels so that filtering does not bleed the background in. Textures are
``(S, S, 3)`` linear albedo; the glTF written back stores them 8-bit sRGB as its
``baseColorTexture`` (glTF 2.0 defines that texture as sRGB-encoded).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from scipy import ndimage

from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import atomic_path, write_png
from ibl_dr.offline.transport import texel_of_points
from ibl_dr.scene.spec import Scene, SceneError, Surface, surface_mesh

#: Texels a chart is padded by (nearest covered texel), against bilinear bleeding at seams.
GUTTER = 3


@dataclass(frozen=True)
class SurfaceTexture:
    """One surface's albedo texture: ``albedo`` ``(S, S, 3)`` linear (row 0 at v = 1, as images
    and glTF store it), ``seen`` ``(S, S)`` texels whose point the capture saw, ``covered``
    texels inside a chart; the world mesh with its ``uv`` ``(V, 2)``; ``uv_source``
    ``"model"`` or ``"xatlas"``."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    albedo: np.ndarray
    seen: np.ndarray
    covered: np.ndarray
    uv_source: str


def _own_uv(surface: Surface, mesh) -> bool:
    uv = mesh.uv
    return (surface.mesh_file is not None and uv is not None and bool(np.isfinite(uv).all())
            and uv.min() >= 0.0 and uv.max() <= 1.0)  # fmt: skip


def uv_mesh(scene: Scene, surface: Surface) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """``(vertices (V, 3) world m, faces (F, 3), uv (V, 2), source)`` of a surface."""
    m = surface_mesh(surface)
    if _own_uv(surface, m):
        return m.vertices, m.faces, m.uv, "model"
    try:
        import xatlas
    except ImportError as e:
        raise SceneError(
            f"{scene.file}: surface {surface.name!r} has no UVs in [0, 1] and the unwrapper "
            "xatlas is not installed (pip install xatlas)"
        ) from e
    vmap, faces, uv = xatlas.parametrize(m.vertices.astype(np.float32), m.faces.astype(np.uint32))
    return m.vertices[vmap], faces.astype(np.int64), uv.astype(np.float64), "xatlas"


@njit(cache=True)
def _rasterise(uv, faces, verts, size, position, covered):
    """Texel centres inside each UV triangle get its barycentric 3D point (row 0 at v = 1)."""
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        x0, y0 = uv[a, 0] * size, (1.0 - uv[a, 1]) * size
        x1, y1 = uv[b, 0] * size, (1.0 - uv[b, 1]) * size
        x2, y2 = uv[c, 0] * size, (1.0 - uv[c, 1]) * size
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue
        lo_x = max(int(np.floor(min(x0, x1, x2))), 0)
        hi_x = min(int(np.ceil(max(x0, x1, x2))), size - 1)
        lo_y = max(int(np.floor(min(y0, y1, y2))), 0)
        hi_y = min(int(np.ceil(max(y0, y1, y2))), size - 1)
        for i in range(lo_y, hi_y + 1):
            for j in range(lo_x, hi_x + 1):
                px, py = j + 0.5, i + 0.5
                w1 = ((px - x0) * (y2 - y0) - (x2 - x0) * (py - y0)) / det
                w2 = ((x1 - x0) * (py - y0) - (px - x0) * (y1 - y0)) / det
                w0 = 1.0 - w1 - w2
                if w0 >= -1e-9 and w1 >= -1e-9 and w2 >= -1e-9:
                    for k in range(3):
                        position[i, j, k] = w0 * verts[a, k] + w1 * verts[b, k] + w2 * verts[c, k]
                    covered[i, j] = True


def rasterise_uv(uv, faces, verts, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``(position (S, S, 3) m, covered (S, S) bool)`` of a mesh laid out by ``uv``."""
    position = np.zeros((size, size, 3))
    covered = np.zeros((size, size), np.bool_)
    _rasterise(np.ascontiguousarray(uv, np.float64), np.ascontiguousarray(faces, np.int64),
               np.ascontiguousarray(verts, np.float64), size, position, covered)  # fmt: skip
    return position, covered


def _pad(img: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """``img`` with the texels within :data:`GUTTER` of a chart set to the nearest chart texel."""
    if not covered.any():
        return img
    dist, (ii, jj) = ndimage.distance_transform_edt(~covered, return_indices=True)
    out = img.copy()
    near = (~covered) & (dist <= GUTTER)
    out[near] = img[ii[near], jj[near]]
    return out


def surface_texture(scene, k: int, rho_env, far, mean, size: int) -> SurfaceTexture:
    """The albedo texture of surface ``k`` from the albedo env map ``rho_env`` ``(H, W, 3)``
    (``far`` ``(H, W)`` the footprint's farthest hit, ``mean`` (3,) the surface's mean)."""
    s = scene.surfaces[k]
    verts, faces, uv, source = uv_mesh(scene, s)
    position, covered = rasterise_uv(uv, faces, verts, size)
    tex = texel_of_points(scene, position[covered], far)
    flat = rho_env.reshape(-1, 3)
    ok = tex >= 0
    ok[ok] = np.isfinite(flat[tex[ok]]).all(axis=1)
    vals = np.where(ok[:, None], flat[np.maximum(tex, 0)], np.asarray(mean, float))
    albedo = np.zeros((size, size, 3))
    albedo[covered] = vals
    seen = np.zeros((size, size), bool)
    seen[covered] = ok
    return SurfaceTexture(s.name, verts, faces, uv, _pad(albedo, covered), seen, covered, source)


def albedo_srgb8(rho: np.ndarray) -> np.ndarray:
    """Linear albedo in [0, 1] → 8-bit sRGB (IEC 61966-2-1), the encoding glTF textures use."""
    import colour

    return np.round(colour.cctf_encoding(np.clip(rho, 0.0, 1.0), function="sRGB") * 255).astype(
        np.uint8
    )


def write_textures(out: Path, textures: list[SurfaceTexture]) -> list[str]:
    """``albedo_textures/<surface>.exr`` (linear) and ``.png`` (8-bit sRGB) per surface, and
    ``model_albedo.glb``: every surface with its texture as the base colour (trimesh's glTF
    exporter). Returns the written paths, relative to ``out``."""
    import PIL.Image
    import trimesh

    d = out / "albedo_textures"
    d.mkdir(exist_ok=True)
    written, sc = [], trimesh.Scene()
    for t in textures:
        write_exr(d / f"{t.name}.exr", t.albedo.astype(np.float32))
        srgb = albedo_srgb8(t.albedo)
        write_png(d / f"{t.name}.png", srgb)
        mat = trimesh.visual.material.PBRMaterial(
            name=t.name, baseColorTexture=PIL.Image.fromarray(srgb), metallicFactor=0.0,
            roughnessFactor=1.0,
        )  # fmt: skip
        visual = trimesh.visual.TextureVisuals(uv=t.uv, material=mat)
        mesh = trimesh.Trimesh(t.vertices, t.faces, visual=visual, process=False)
        sc.add_geometry(mesh, node_name=t.name, geom_name=t.name)
        written += [f"albedo_textures/{t.name}.exr", f"albedo_textures/{t.name}.png"]
    with atomic_path(out / "model_albedo.glb") as tmp:
        tmp.write_bytes(sc.export(file_type="glb"))
    return [*written, "model_albedo.glb"]
