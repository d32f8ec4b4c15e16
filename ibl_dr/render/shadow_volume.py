"""Shadow-volume geometry for a directional light (the sun): casters, silhouettes, volumes.

Reference: F. C. Crow, "Shadow algorithms for computer graphics", SIGGRAPH 1977; the depth-fail
count with volumes closed at infinity, C. Everitt and M. J. Kilgard, "Practical and robust
stenciled shadow volumes for hardware-accelerated rendering", NVIDIA 2002.

A caster must be a closed, consistently wound 2-manifold: then each of its shadow volumes is a
closed surface, and a ray from the eye crosses it an even number of times — the stencil count
is the number of volumes the visible point lies in. :func:`prepare_caster` checks that (after
merging coincident vertices and dropping degenerate and duplicate faces) and repairs what
trimesh can (planar holes such as the open bottom of a box standing on the ground are closed by
``fill_holes``, flipped faces by ``fix_winding``). A caster still not closed would leak light
or streak; the renderer gives it a shadow map instead (:attr:`Caster.closed` False, ``why``).

Volume of a closed caster for light direction ``l`` (unit, toward the light): the faces facing
away from the light (``n·l ≤ 0``, the *dark cap*) swept along ``−l`` to infinity. Its boundary,
wound outward: the dark faces with their winding reversed (near cap); the same faces at
infinity, homogeneous ``(−l, 0)`` (far cap); and for every silhouette edge (between a lit and a
dark face) the quad from the edge to infinity (sides). Starting the volume at the dark faces,
not the lit ones, keeps the caster's lit faces outside their own volume: no self-shadowing
acne on them, while parts of the caster shade other parts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ibl_dr.core.geometry import TriangleMesh

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Caster:
    """A shadow caster. ``vertices`` ``(V, 3)`` m (merged), ``faces`` ``(F, 3)`` outward CCW,
    ``face_normals`` ``(F, 3)`` unit; ``edge_faces`` ``(E, 2)`` the two faces of each edge and
    ``edge_vertices`` ``(E, 2)`` its vertices in the winding order of ``edge_faces[:, 0]``
    (only for a closed caster). ``closed``: a closed 2-manifold (shadow volumes apply);
    ``repaired``: what was done to make it one (empty if nothing); ``why``: why it is not."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_normals: np.ndarray
    edge_faces: np.ndarray
    edge_vertices: np.ndarray
    closed: bool
    repaired: str = ""
    why: str = ""


def prepare_caster(name: str, mesh: TriangleMesh) -> Caster:
    """A :class:`Caster` from a world-space mesh: merged, cleaned, repaired where trimesh can;
    logs what was repaired and which casters fall back to a shadow map."""
    import trimesh

    if mesh.n_faces == 0:
        raise ValueError(f"shadow caster {name!r}: the mesh has no faces")
    tm = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)
    tm.update_faces(tm.nondegenerate_faces())
    tm.update_faces(tm.unique_faces())
    tm.remove_unreferenced_vertices()
    done = []
    if not tm.is_watertight:
        n_before = len(tm.faces)
        trimesh.repair.fill_holes(tm)
        if len(tm.faces) > n_before:
            done.append(f"closed holes with {len(tm.faces) - n_before} faces")
    if tm.is_watertight and not tm.is_winding_consistent:
        trimesh.repair.fix_winding(tm)
        done.append("fixed winding")
    if tm.is_watertight and tm.volume < 0:
        tm.invert()
        done.append("inverted (inward normals)")
    closed = bool(tm.is_watertight and tm.is_winding_consistent and tm.volume > 0)
    why = ""
    if not closed:
        n_open = int(np.sum(np.bincount(tm.edges_unique_inverse) == 1))
        why = f"not a closed 2-manifold after repair ({n_open} boundary edges)"
        log.info("shadow caster %r: %s; it casts through a shadow map", name, why)
    elif done:
        log.info("shadow caster %r repaired: %s", name, "; ".join(done))
    v = np.asarray(tm.vertices, dtype=np.float64)
    f = np.asarray(tm.faces, dtype=np.int64)
    fn = np.asarray(tm.face_normals, dtype=np.float64)
    ef = np.zeros((0, 2), np.int64)
    ev = np.zeros((0, 2), np.int64)
    if closed:
        ef, ev = _edges_in_winding_order(f)
    return Caster(name, v, f, fn, ef, ev, closed, "; ".join(done), why)


def _edges_in_winding_order(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(edge_faces (E, 2), edge_vertices (E, 2))`` of a closed, consistently wound mesh: each
    undirected edge once, its vertices ordered as in the winding of ``edge_faces[:, 0]`` (the
    other face runs it the other way)."""
    F = len(faces)
    directed = np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2)
    owner = np.repeat(np.arange(F), 3)
    key = np.sort(directed, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    k, d, o = key[order], directed[order], owner[order]
    if len(k) % 2 or not np.all(k[0::2] == k[1::2]):
        raise ValueError("edges: the mesh is not closed (an edge without exactly two faces)")
    first, second = slice(0, None, 2), slice(1, None, 2)
    if np.any(np.all(d[first] == d[second], axis=1)):
        raise ValueError("edges: inconsistent winding (an edge run the same way by both faces)")
    return np.stack([o[first], o[second]], axis=1), d[first]


def _volume_triangles(caster: Caster, l: np.ndarray) -> np.ndarray:
    """Index triangles ``(T, 3)`` of the shadow volume into ``[vertices; vertices at infinity]``
    (index ``i + V`` is vertex ``i`` swept to infinity along ``−l``), wound outward."""
    if not caster.closed:
        raise ValueError(f"shadow_volume: caster {caster.name!r} is not closed ({caster.why})")
    V = len(caster.vertices)
    lit = caster.face_normals @ l > 0
    dark = caster.faces[~lit]
    f0_lit = lit[caster.edge_faces[:, 0]]
    sil = f0_lit != lit[caster.edge_faces[:, 1]]
    # each silhouette edge as the dark face runs it: edge_vertices follows face 0
    ab = caster.edge_vertices[sil]
    ab = np.where(f0_lit[sil][:, None], ab[:, ::-1], ab)
    a, b = ab[:, 0], ab[:, 1]
    near = dark[:, ::-1]  # reversed: the volume lies behind the dark faces
    far = dark + V
    # the reversed near cap runs the edge b→a; the side quad runs it a→b
    side1 = np.stack([a, b, b + V], axis=1)
    side2 = np.stack([a, b + V, a + V], axis=1)
    return np.concatenate([near, far, side1, side2], axis=0)


def shadow_volume(caster: Caster, l: np.ndarray) -> np.ndarray:
    """Triangles of the shadow volume of a closed ``caster`` for light direction ``l`` (unit,
    toward the light), as homogeneous vertices ``(3·T, 4)`` float32 — ``w = 0`` at infinity,
    for a projection with an infinite far plane — wound outward (module docstring). Empty when
    no face faces away from the light."""
    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    tri = _volume_triangles(caster, l)
    V = len(caster.vertices)
    hom = np.zeros((2 * V, 4))
    hom[:V, :3], hom[:V, 3] = caster.vertices, 1.0
    hom[V:, :3] = -l
    return np.ascontiguousarray(hom[tri.reshape(-1)], dtype=np.float32)


def finite_volume_mesh(caster: Caster, l: np.ndarray, length: float):
    """The shadow volume with infinity replaced by ``length`` m along ``−l``, as a
    :class:`trimesh.Trimesh` (for checks: closed, wound outward)."""
    import trimesh

    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    tri = _volume_triangles(caster, l)
    v = np.concatenate([caster.vertices, caster.vertices - length * l])
    return trimesh.Trimesh(v, tri, process=False)


def is_backdrop_plane(mesh, camera_pos: np.ndarray, region_pts: np.ndarray) -> bool:
    """A planar surface with the camera and the whole probe region on its front side casts no
    shadow anything visible could receive (the ground)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n = n[np.linalg.norm(n, axis=1) > 0]
    if len(n) == 0:
        return False
    n0 = n[0] / np.linalg.norm(n[0])
    if np.max(np.abs((v - v[0]) @ n0)) > 1e-6 * (1 + np.ptp(v, axis=0).max()):
        return False
    side = np.concatenate([camera_pos[None], region_pts]) - v[0]
    return bool(np.all(side @ n0 > 0) or np.all(side @ n0 < 0))


@dataclass(frozen=True)
class CasterSets:
    """The paper's two caster sets (``"real"``, ``"virtual"``) sorted by how they cast:
    ``volumes`` the closed casters (shadow volumes), ``mapped`` ``(buffer, vertices (V, 3))`` of
    the others (a shadow map each set), ``log`` one line per caster saying which and why."""

    volumes: dict[str, list[Caster]]
    mapped: dict[str, list[tuple[object, np.ndarray]]]
    log: list[str]


def sort_casters(sets: dict, camera_pos: np.ndarray, region_pts: np.ndarray) -> CasterSets:
    """Sort ``sets`` ``{"real" | "virtual": [(name, mesh, buffer), …]}`` (``buffer``: the mesh's
    GL buffers, kept for the shadow map) into :class:`CasterSets`; a real backdrop plane
    (:func:`is_backdrop_plane`, ``region_pts`` ``(8, 3)`` the probe region's corners) casts
    nothing."""
    volumes: dict[str, list[Caster]] = {"real": [], "virtual": []}
    mapped: dict[str, list] = {"real": [], "virtual": []}
    lines: list[str] = []
    for kind in ("real", "virtual"):
        for name, mesh, buf in sets[kind]:
            if kind == "real" and is_backdrop_plane(mesh, camera_pos, region_pts):
                lines.append(f"{kind} {name}: backdrop plane, casts nothing visible")
                continue
            c = prepare_caster(name, mesh)
            if c.closed:
                volumes[kind].append(c)
                how = f"shadow volume ({c.repaired})" if c.repaired else "shadow volume"
            else:
                mapped[kind].append((buf, c.vertices))
                how = f"shadow map: {c.why}"
            lines.append(f"{kind} {name}: {how}")
    return CasterSets(volumes=volumes, mapped=mapped, log=lines)
