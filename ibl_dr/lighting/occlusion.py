"""Sky occlusion of the real scene by the virtual objects (beyond the paper).

A virtual object hides part of the sky (and of the lit real surfaces) from the real surface
around it — the contact shadow under a statue, darker ground beside it even when the sun is
hidden. The paper darkens the real scene only in the object's *sun* shadow; the
differential-rendering reference (:mod:`ibl_dr.evaluate.differential`) shows the rest: up to 40 % of
the radiance near the object's base, several ΔE2000 (``docs/EVALUATE.md``).

:func:`object_sky_occlusion` gives, per camera pixel of a real surface, ``ao`` = the fraction of
the cosine-weighted hemisphere whose first hit is a virtual object (Mitsuba rays against the
real model and the objects together; a direction the real model blocks first is not the
object's). The renderer then removes that fraction of the ambient irradiance,
``E_amb → (1 − ao)·E_amb`` (the light the object itself reflects back is not added: its
radiance is lower than the sky's it hides except on its sunlit side). It depends on the scene
and the objects' poses only, so it is computed once per pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ibl_dr.core.envmap import sh9_basis
from ibl_dr.lighting.volume import lighting_source, source_index, surface_remap
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.scene.spec import virtual_mesh


def object_sky_occlusion(
    scene, *, rays: int = 128, radius: float = 2.0, seed: int = 0, camera_gbuffer=None
):
    """``ao`` ``(H, W)`` float32 in [0, 1] for the scene camera (0 on the objects, on sky and
    farther than ``radius`` × the objects' bounding-box diagonal from their centre);
    ``camera_gbuffer``: the real scene's camera G-buffer when the caller has it."""

    w, h = scene.camera.resolution
    ao = np.zeros((h, w), np.float32)
    if not scene.virtual_objects:
        return ao
    g = camera_gbuffer or O.camera_gbuffer(scene)
    v = np.concatenate([virtual_mesh(o).vertices for o in scene.virtual_objects])
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre, reach = (lo + hi) / 2, radius * float(np.linalg.norm(hi - lo))
    near = ~g.sky & (np.linalg.norm(np.nan_to_num(g.position) - centre, axis=-1) < reach)
    if not near.any():
        return ao
    p, n = g.position[near].astype(np.float64), g.normal[near].astype(np.float64)
    full, virtual = _model_and_objects(scene)
    _, blocked = _cosine_hits_on_objects(full, virtual, p, n, rays, seed)
    ao[near] = blocked.reshape(len(p), rays).mean(axis=1)
    return ao


def _model_and_objects(scene):
    """The Mitsuba scene of the real model and the virtual objects, and which of its shapes
    are objects ``(n_shapes,)`` bool."""

    full = MS.build(scene, include_virtual=True)
    return full, np.array([i.startswith(MS.VIRTUAL_PREFIX) for i in R.shape_ids(full)])


def past_the_objects(hits, blocked, o, d, full, real_mscene):
    """What each ray ``(o, d)`` ``(N, 3)`` sees without the virtual objects, as
    :class:`ibl_dr.mitsuba.wrappers.RayHits` of ``real_mscene`` (the model alone): its own
    first hit ``hits`` in ``full`` (model and objects) where that is no object (``blocked``
    ``(N,)`` false: the same surface either way), a ray cast into the model alone where it
    is. Shape indices are ``real_mscene``'s."""
    real_ids = R.shape_ids(real_mscene)
    to_real = np.array([real_ids.index(i) if i in real_ids else -1 for i in R.shape_ids(full)])
    past = R.cast_rays(real_mscene, o[blocked], d[blocked])
    idx = np.where(hits.shape_index >= 0, to_real[np.maximum(hits.shape_index, 0)], -1)
    out = {}
    for k in ("valid", "position", "normal", "distance", "back"):
        a = getattr(hits, k).copy()
        a[blocked] = getattr(past, k)
        out[k] = a
    idx[blocked] = past.shape_index
    return R.RayHits(shape_index=idx, **out)


def stratified_cosine_rays(p: np.ndarray, n: np.ndarray, rays: int, seed: int, eps=1e-4):
    """Origins and directions ``(N·rays, 3)`` of ``rays`` cosine-distributed directions about
    each unit normal ``n`` ``(N, 3)`` from ``p`` (offset ``eps`` along ``n``): one Fibonacci
    lattice of the unit square (shifted by ``seed``), mapped by ``r = √u₁``, ``φ = 2πu₂`` into
    each normal's frame (T. Duff et al., "Building an orthonormal basis, revisited", JCGT
    2017). The same pattern at every point: neighbouring points of one surface get the same
    directions, so their estimates err alike (a smooth error, not per-pixel noise), and the
    lattice's stratification makes that error small."""
    i = np.arange(rays) + 0.5
    shift = np.random.default_rng(seed).random(2)
    u1 = np.mod(i / rays + shift[0], 1.0)
    u2 = np.mod(i * (np.sqrt(5.0) - 1.0) / 2.0 + shift[1], 1.0)
    r, phi = np.sqrt(u1), 2.0 * np.pi * u2
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - u1)], axis=1)
    n = np.asarray(n, np.float64)
    sgn = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sgn + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sgn * n[:, 0] ** 2 * a, sgn * b, -sgn * n[:, 0]], axis=1)
    bt = np.stack([b, sgn + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    d = (
        local[None, :, 0:1] * t[:, None]
        + local[None, :, 1:2] * bt[:, None]
        + local[None, :, 2:3] * n[:, None]
    ).reshape(-1, 3)
    o = np.repeat(np.asarray(p, np.float64) + eps * n, rays, axis=0)
    return o, d


def _cosine_hits_on_objects(full, virtual, p, n, rays: int, seed: int):
    """``rays`` cosine rays about each unit normal ``n`` from ``p`` ``(N, 3)``
    (:func:`stratified_cosine_rays`): their hits and ``(N·rays,)`` whether the first hit is a
    virtual object."""
    o, d = stratified_cosine_rays(p, n, rays, seed)
    hits = R.cast_rays(full, o, d)
    return hits, hits.valid & virtual[np.maximum(hits.shape_index, 0)]


# --------------------------------------------------------------------------- the light exchanged


@dataclass
class LightExchange:
    r"""What the virtual objects take from and give to the real surfaces around them, per
    camera pixel, in radiance (beyond the paper; the uniform ``ao`` of
    :func:`object_sky_occlusion` assumes the hidden light is the average ambient and that the
    object sends none back).

    For the ``M`` cosine rays of a real-surface pixel ``x`` (normal ``n``), with ``L(ω)`` the
    radiance the real scene alone shows along a ray — the relit env map's source vector, as
    the probes gather it (:func:`ibl_dr.lighting.volume.source_index`) — and the rays ``ω_i ∈ O``
    whose first hit is an object at a point ``h_i`` of normal ``n_i``:

        E_amb(x) = π/M·Σ_i L(ω_i)                        (no object: the env model's ambient)
        lost(x)  = π/M·Σ_{i∈O} L(ω_i)                    (what the objects hide)
        gained(x) = 1/M·Σ_{i∈O} ρ_o·(E_o(h_i) + Pd·max(n_i·l, 0)·s(h_i))

    ``E_o`` the object's ambient irradiance at the hit's nearest vertex (its probe irradiance
    times its own occlusion factor, as the object pass shades it) and ``s`` the sun's
    visibility there (a shadow ray against the model and the objects). All three are linear in
    ``Pa`` and ``Pd`` for a sun direction; per frame :meth:`occlusion` gives the factor
    ``a = (lost − gained) / E_amb`` ``(N, 3)`` the renderer applies to its own ambient model
    (``c·Pa + b·Pd``, :mod:`ibl_dr.render.realtime`), so the two models' common scale cancels.
    ``a`` may be negative (a bright object next to a dark wall gives more than it hides).

    ``pixels`` ``(N,)`` flat camera pixels (``row·W + col``); ``ao`` ``(H, W)`` the blocked
    fraction (the pixels' window, and the uniform model); ``seen``, ``hidden`` sparse
    ``(N, n_source)``: π/M at the source index of every ray / of the blocked rays;
    per object: ``to_vertex`` sparse ``(N, n_used)`` (1/M at each hit's vertex among
    ``used``), ``hit_row`` ``(n_hits,)`` the pixel of each hit, ``hit_position``,
    ``hit_normal`` ``(n_hits, 3)``; ``mscene`` the model and the objects (for the shadow
    rays); ``positions`` ``(N, 3)`` the pixels' points (m). Depends on the objects' poses
    only; the sun terms are cached per relight basis."""

    pixels: np.ndarray
    ao: np.ndarray
    seen: object
    hidden: object
    to_vertex: list
    used: list
    hit_row: list
    hit_position: list
    hit_normal: list
    rays: int
    mscene: object
    positions: np.ndarray

    def __post_init__(self):
        self.lost_irradiance = np.zeros((len(self.pixels), 3))

    def ground_link(self, so: SelfOcclusion) -> list:
        """Let the objects see the real surfaces around them as the exchange leaves them: each
        ray of the objects' own occlusion (``so``) that hits a real surface at one of this
        exchange's pixels (within 1.5 × their spacing) brings that pixel's lost ambient,
        ``ρ_y·a(y)·E_amb(y)/M``, off its vertex's ambient (:meth:`occlusion`'s ``ground``; the
        probes see that surface unshaded by the objects; the renderer takes the same off the
        objects' ambient, :meth:`ambient_offset`). Per object ``(all, used)``: per channel a
        sparse ``(n_vertices, N)`` matrix, and its rows at the vertices the exchange reads."""
        from scipy.sparse import csr_matrix
        from scipy.spatial import cKDTree

        tree = cKDTree(self.positions)
        step = float(np.median(tree.query(self.positions, k=2)[0][:, 1]))
        out = []
        for u, V, iv, y, rho in zip(
            self.used, so.V, so.real_vertex, so.real_position, so.real_albedo, strict=True
        ):
            # bounded: a hit far from every pixel is not looked for (inf, row N), not matched
            dist, row = (
                tree.query(y, distance_upper_bound=1.5 * step)
                if len(y)
                else (np.zeros(0), np.zeros(0, int))
            )
            ok = dist < 1.5 * step
            shape = (len(V), len(self.pixels))
            C = [
                csr_matrix((rho[ok, c] / so.rays, (iv[ok], row[ok])), shape=shape) for c in range(3)
            ]
            out.append((C, [m[u] for m in C]))
        return out

    def ambient_offset(self, ground: list, lost: np.ndarray | None = None) -> list[np.ndarray]:
        """Per object ``(n_vertices, 3)``: minus the irradiance its vertices lose with the real
        surfaces around them (:meth:`ground_link`'s) when the surfaces lose ``lost`` ``(N, 3)``
        (default: as in the last :meth:`occlusion`)."""
        aE = self.lost_irradiance if lost is None else lost
        return [-np.stack([C[c] @ aE[:, c] for c in range(3)], axis=1) for C, _ in ground]

    def sun_terms(self, basis, layout, *, source: np.ndarray | None = None) -> dict:
        """Per relight ``basis`` (the caller keeps them while its sun stays: shadow rays):
        ``E_amb`` and ``lost`` per unit
        ``Pa`` and per unit ``Pd`` (``"seen_a"``, ``"seen_d"``, ``"lost_a"``, ``"lost_d"``, each
        ``(N, 3)``) and, per object, ``g`` ``(N,)`` = 1/M·Σ max(n_i·l, 0)·s(h_i). ``source``:
        the basis's :func:`ibl_dr.lighting.volume.lighting_source` when the caller has it."""

        # per unit Pa and per unit Pd side by side: one product each
        ad = lighting_source(layout, basis) if source is None else source
        seen, lost = self.seen @ ad, self.hidden @ ad
        out = {
            "seen_a": seen[:, :3], "seen_d": seen[:, 3:],
            "lost_a": lost[:, :3], "lost_d": lost[:, 3:], "g": [],
        }  # fmt: skip
        l = np.asarray(basis.l, np.float64) / np.linalg.norm(basis.l)
        for row, p, n in zip(self.hit_row, self.hit_position, self.hit_normal, strict=True):
            g = np.zeros(len(self.pixels))
            c = n @ l
            lit = c > 0
            if lit.any():
                o = p[lit] + 1e-4 * n[lit]
                s = ~R.blocked(self.mscene, o, np.broadcast_to(l, o.shape))
                np.add.at(g, row[lit], c[lit] * s)
            out["g"].append(g / self.rays)
        return out

    def occlusion(
        self, Pa, Pd, basis, layout, E_objects, albedos, ground=None, terms=None
    ) -> np.ndarray:
        """``a`` ``(N, 3)`` for the frame's ``Pa``, ``Pd`` (RGB; ``Pd`` 0 without a sun) and
        relight ``basis``; ``E_objects``: per object, its ambient irradiance ``(n_used, 3)`` at
        its ``used`` vertices; ``albedos``: per object, ``ρ_o`` RGB; ``ground``: :meth:`ground_link`
        (then a second round, the objects lit by the surfaces as the first left them), or None;
        ``terms``: :meth:`sun_terms` of ``basis`` when the caller has them. 0 where ``E_amb``
        is 0."""
        net, E = self.occlusion_parts(Pa, Pd, basis, layout, E_objects, albedos, ground, terms)
        a = occlusion_factor(net, E)
        self.lost_irradiance = a * E
        return a

    def occlusion_parts(self, Pa, Pd, basis, layout, E_objects, albedos, ground=None,
                        terms=None, lit=None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """``(net, E)`` ``(N, 3)`` each, :meth:`occlusion`'s ``a = net/E`` before the division
        (``a·E``, the irradiance the surfaces lose, is ``net`` where ``E > 0``): both linear in
        ``Pa``, ``Pd`` and the objects' irradiance, channel by channel, when ``lit`` (the pixels
        and channels taken as receiving ambient light, for the second round; default
        ``E > 0``) is given (:class:`ExchangeResponse`)."""
        Pa = np.asarray(Pa, np.float64).reshape(1, 3)
        Pd = np.asarray(Pd, np.float64).reshape(1, 3)
        t = self.sun_terms(basis, layout) if terms is None else terms
        E = t["seen_a"] * Pa + t["seen_d"] * Pd
        lost = t["lost_a"] * Pa + t["lost_d"] * Pd

        def net_of(E_obj):
            net = lost.copy()
            for W, g, Eo, rho in zip(self.to_vertex, t["g"], E_obj, albedos, strict=True):
                rho = np.asarray(rho, np.float64).reshape(1, 3)
                net -= rho * (W @ np.asarray(Eo, np.float64) + g[:, None] * Pd)
            return net

        net = net_of(E_objects)
        if ground is not None:
            # one more round: the objects lit by the surfaces as the first round left them
            aE = np.where(E > 0 if lit is None else lit, net, 0.0)
            net = net_of([
                np.asarray(Eo, np.float64)
                - np.stack([Cu[c] @ aE[:, c] for c in range(3)], axis=1)
                for Eo, (_, Cu) in zip(E_objects, ground, strict=True)
            ])  # fmt: skip
        return net, E


def occlusion_factor(net: np.ndarray, E: np.ndarray) -> np.ndarray:
    """``a = net/E`` ``(N, 3)`` where ``E > 0``, 0 where a pixel receives no ambient light."""
    return np.divide(net, E, out=np.zeros_like(net), where=E > 0)


@dataclass(frozen=True)
class ExchangeResponse:
    """The light exchange of one sun and relight basis per unit ``Pa`` and per unit ``Pd``:
    ``E``, ``net`` ``(2, N, 3)`` (:meth:`LightExchange.occlusion_parts`) and per object the
    ambient ``offset`` ``(2, n_vertices, 3)``; every term is linear in ``Pa``, ``Pd`` channel by
    channel (the probes' ``L = A·Pa + B·Pd``, the sun fill ``∝ Pd``), so a frame's occlusion is
    ``a = (net_a·Pa + net_d·Pd)/(E_a·Pa + E_d·Pd)`` — :meth:`LightExchange.occlusion` to
    rounding, where the pixels receiving ambient light are those of the response
    (:meth:`at`). ``lit``: ``E_a > 0 | E_d > 0``; ``sun_only``: some pixel lit by the sun
    alone (``E_a = 0 < E_d``)."""

    E: np.ndarray
    net: np.ndarray
    offset: list
    lit: np.ndarray
    sun_only: bool

    @classmethod
    def of(cls, parts) -> ExchangeResponse | None:
        """From ``parts(Pa, Pd, lit)`` → ``(net, E, offsets)`` at unit lighting (two calls, four
        where some pixels receive ambient light under one of them alone); None when some
        ``E`` per unit is negative (then no ratio of the two is safe)."""
        ones, zeros = np.ones(3), np.zeros(3)
        na, Ea, oa = parts(ones, zeros, None)
        nd, Ed, od = parts(zeros, ones, None)
        if (Ea < 0).any() or (Ed < 0).any():
            return None
        lit = (Ea > 0) | (Ed > 0)
        if not np.array_equal(Ea > 0, lit):  # again, with the response's lit pixels
            na, _, oa = parts(ones, zeros, lit)
        if not np.array_equal(Ed > 0, lit):
            nd, _, od = parts(zeros, ones, lit)
        sun_only = bool(((Ea == 0) & (Ed > 0)).any())
        offset = [np.stack([a, d]) for a, d in zip(oa, od, strict=True)]
        return cls(np.stack([Ea, Ed]), np.stack([na, nd]), offset, lit, sun_only)

    def at(self, Pa, Pd) -> tuple[np.ndarray, list] | None:
        """``(a, offsets)`` for the frame's ``Pa``, ``Pd`` (RGB), or None where the pixels
        receiving ambient light differ from the response's (some ``Pa ≤ 0``, or ``Pd = 0`` with
        :attr:`sun_only`): then the direct way."""
        Pa = np.asarray(Pa, np.float64).reshape(3)
        Pd = np.asarray(Pd, np.float64).reshape(3)
        if not (np.all(Pa > 0) and np.all(Pd >= 0)) or (self.sun_only and not np.all(Pd > 0)):
            return None
        E = self.E[0] * Pa + self.E[1] * Pd
        net = self.net[0] * Pa + self.net[1] * Pd
        a = occlusion_factor(net, E)
        return a, [o[0] * Pa + o[1] * Pd for o in self.offset]


def object_light_exchange(
    scene,
    layout,
    surface_id: np.ndarray,
    far: np.ndarray,
    real_mscene,
    *,
    rays: int = 128,
    radius: float = 2.0,
    seed: int = 0,
    camera_gbuffer=None,
) -> LightExchange | None:
    """The :class:`LightExchange` of the scene camera's real-surface pixels within ``radius`` ×
    the objects' bounding-box diagonal of their centre (None when there are none, or no
    objects). ``layout``: the probe layout (its source vector); ``surface_id``, ``far``
    ``(H, W)``: the env map's, as :func:`ibl_dr.lighting.volume.probe_layout`; ``real_mscene``: the
    real-scene model alone (what a blocked ray sees past the object)."""
    from scipy.sparse import csr_matrix
    from scipy.spatial import cKDTree

    if not scene.virtual_objects:
        return None
    w, h = scene.camera.resolution
    g = camera_gbuffer or O.camera_gbuffer(scene)
    meshes = [virtual_mesh(o) for o in scene.virtual_objects]
    v = np.concatenate([m.vertices for m in meshes])
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre, reach = (lo + hi) / 2, radius * float(np.linalg.norm(hi - lo))
    near = ~g.sky & (np.linalg.norm(np.nan_to_num(g.position) - centre, axis=-1) < reach)
    if not near.any():
        return None
    pixels = np.flatnonzero(near.ravel())
    p, n = g.position[near].astype(np.float64), g.normal[near].astype(np.float64)
    full, virtual = _model_and_objects(scene)
    o, d = stratified_cosine_rays(p, n, rays, seed)
    hits = R.cast_rays(full, o, d)
    blocked = hits.valid & virtual[np.maximum(hits.shape_index, 0)]
    real = past_the_objects(hits, blocked, o, d, full, real_mscene)
    idx = source_index(scene, real, d, surface_id, far, surface_remap(scene, real_mscene))
    n_src = 2 * surface_id.size + len(scene.surfaces)
    row = np.repeat(np.arange(len(p)), rays)
    shape = (len(p), n_src)
    seen = csr_matrix((np.full(len(row), np.pi / rays), (row, idx)), shape=shape)
    hidden = csr_matrix(
        (np.full(int(blocked.sum()), np.pi / rays), (row[blocked], idx[blocked])), shape=shape
    )
    ids = R.shape_ids(full)
    to_vertex, used, hit_row, hit_pos, hit_nrm = [], [], [], [], []
    for obj, m in zip(scene.virtual_objects, meshes, strict=True):
        shape_k = ids.index(MS.VIRTUAL_PREFIX + obj.name)
        on = blocked & (hits.shape_index == shape_k)
        pk = hits.position[on]
        vk = cKDTree(np.asarray(m.vertices, np.float64)).query(pk)[1]
        u, col = np.unique(vk, return_inverse=True)
        to_vertex.append(
            csr_matrix((np.full(len(col), 1.0 / rays), (row[on], col)), shape=(len(p), len(u)))
        )
        used.append(u)
        hit_row.append(row[on])
        hit_pos.append(pk)
        hit_nrm.append(hits.normal[on])
    ao = np.zeros((h, w), np.float32)
    ao.ravel()[pixels] = blocked.reshape(len(p), rays).mean(axis=1)
    return LightExchange(
        pixels, ao, seen, hidden, to_vertex, used, hit_row, hit_pos, hit_nrm, rays, full, p
    )


# --------------------------------------------------------------------------- the objects' own


@dataclass
class SelfOcclusion:
    """The virtual objects' occlusion of their own ambient light, per object (module
    docstring of :func:`object_self_occlusion`): ``V`` ``(n_vertices,)`` visibility; for each
    cosine ray that hit a virtual object, ``hit_vertex`` (its vertex), ``hit_position``,
    ``hit_normal`` (unit, facing the ray's origin) and ``hit_albedo`` (RGB, the hit object's);
    the same for the rays that hit a real surface, ``real_vertex``, ``real_position``,
    ``real_normal``, ``real_albedo`` (its surface's mean albedo); ``rays`` per vertex;
    ``mscene`` the Mitsuba scene (model and objects) and ``real_mscene`` the model alone;
    for :meth:`ambient_exchange`, per object ``hidden_sh`` ``(n_vertices, 9)`` = π/M·Σ Y(ω_i)
    over the rays that hit an object (the SH basis, :func:`ibl_dr.core.envmap.sh9_basis`) and
    ``hit_target`` the vertex nearest each such hit, as an index into all objects' vertices
    in order (``first`` ``(n_objects,)`` the first index of each object)."""

    V: list
    hit_vertex: list
    hit_position: list
    hit_normal: list
    hit_albedo: list
    real_vertex: list
    real_position: list
    real_normal: list
    real_albedo: list
    rays: int
    mscene: object
    real_mscene: object
    hidden_sh: list = field(default_factory=list)
    hit_target: list = field(default_factory=list)
    first: np.ndarray = field(default_factory=lambda: np.zeros(0, int))

    def __post_init__(self):
        self._G = None

    def ambient_exchange(self, E0: list, L: list, extra: list, rounds: int = 3) -> list:
        r"""Per object ``(n_vertices, 3)``: the ambient irradiance of its vertices with the
        objects in the way, by radiance (beyond the paper; the ``V``-based fit of
        :func:`multi_bounce` assumes the hidden light is the average one and that the
        occluder is lit like the receiver). With ``E0`` the probes' irradiance at each vertex
        and normal, ``L`` ``(n_vertices, 9, 3)`` the probes' radiance SH there (both per
        object) and ``extra`` the rest of the light each vertex receives (its sun fill and
        offsets, per object ``(n_vertices, 3)``):

            A(v) = E0(v) − Σ_k hidden_sh(v)_k·L(v)_k + 1/M·Σ_{hits h} ρ_h·(A(h) + extra(h))

        — the probe radiance the objects hide from ``v`` replaced by the light they reflect
        towards it (each hit read at its nearest vertex ``h``), by ``rounds`` Jacobi steps
        from ``A = E0 − hidden``."""
        from scipy.sparse import csr_matrix

        n_all = sum(len(v) for v in self.V)
        if self._G is None:
            rows = np.concatenate(
                [f + iv for f, iv in zip(self.first, self.hit_vertex, strict=True)]
            )
            cols = np.concatenate(self.hit_target)
            rho = np.concatenate(self.hit_albedo).reshape(-1, 3)
            self._G = [
                csr_matrix((rho[:, c] / self.rays, (rows, cols)), shape=(n_all, n_all))
                for c in range(3)
            ]
        E0, L, extra = (
            np.concatenate([np.asarray(a, np.float64) for a in x]) for x in (E0, L, extra)
        )
        hidden_sh = np.concatenate(self.hidden_sh)
        base = E0 - np.einsum("nk,nkc->nc", hidden_sh, L)
        A = base.copy()
        for _ in range(int(rounds)):
            A = base + np.stack([self._G[c] @ (A[:, c] + extra[:, c]) for c in range(3)], axis=1)
        return np.split(A, self.first[1:])

    def sun_fill(self, l) -> list[np.ndarray]:
        """Per object ``(n_vertices, 3)``: the irradiance per unit ``Pd`` that the sun brings
        each vertex by way of nearby surfaces and that its probe irradiance does not hold
        (cosine-weighted estimates of ``∫ L cos``, ``L = ρ/π·Pd·max(n·l, 0)·s`` at the hits):

            fill = 1/M·Σ_{hits on objects} ρ_h·max(n_h·l, 0)·s_h
                 − 1/M·Σ_{hits on real surfaces} ρ_y·max(n_y·l, 0)·[sunlit without the objects,
                                                                  shaded by them]

        — the light of the objects' sunlit parts, which the probes (gathered against the real
        scene) cannot see, less that of the real surfaces the objects themselves shade (the
        ground under an object, which the probes see sunlit). ``s`` by shadow rays against the
        model and the objects (and the model alone)."""
        l = np.asarray(l, np.float64) / np.linalg.norm(l)
        out = []
        for k, V in enumerate(self.V):
            g = np.zeros((len(V), 3))
            for iv, p, n, rho, lost in (
                (self.hit_vertex[k], self.hit_position[k], self.hit_normal[k],
                 self.hit_albedo[k], False),
                (self.real_vertex[k], self.real_position[k], self.real_normal[k],
                 self.real_albedo[k], True),
            ):  # fmt: skip
                c = n @ l if len(iv) else np.zeros(0)
                lit = c > 0
                if not lit.any():
                    continue
                o = p[lit] + 1e-4 * n[lit]
                d = np.broadcast_to(l, o.shape)
                s = ~R.blocked(self.mscene, o, d)
                if lost:  # sunlit without the objects, in their shadow with them
                    s = ~s & ~R.blocked(self.real_mscene, o, d)
                np.add.at(g, iv[lit], (-1.0 if lost else 1.0) * (c[lit] * s)[:, None] * rho[lit])
            out.append((g / self.rays).astype(np.float32))
        return out


def object_self_occlusion(
    scene, *, rays: int = 64, seed: int = 0, surface_albedo: dict | None = None
) -> SelfOcclusion:
    """The objects' occlusion of their own ambient: per vertex, the fraction ``V`` of the
    cosine-weighted hemisphere (about its normal) whose first hit is *not* a virtual object —
    what the probes' ambient misses at a vertex, since the probes see the real scene alone —
    and the rays that did hit one or a real surface (for :meth:`SelfOcclusion.sun_fill`).
    Mitsuba rays against the real model and the objects together, as
    :func:`object_sky_occlusion`. ``surface_albedo``: ``{surface: RGB}`` (the offline maps'
    means; by default each surface's prior, or grey 0.5). Depends on the objects' poses only."""
    from scipy.spatial import cKDTree

    if not scene.virtual_objects:
        return SelfOcclusion([], [], [], [], [], [], [], [], [], rays, None, None)
    full, virtual = _model_and_objects(scene)
    ids = R.shape_ids(full)
    rho_shape = np.array([_shape_albedo(scene, i, surface_albedo) for i in ids] + [[0.0, 0.0, 0.0]])
    out = SelfOcclusion([], [], [], [], [], [], [], [], [], rays, full, O.real_scene(scene))
    meshes = [virtual_mesh(o) for o in scene.virtual_objects]
    out.first = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    trees = {
        ids.index(MS.VIRTUAL_PREFIX + o.name): (cKDTree(np.asarray(m.vertices, np.float64)), f)
        for o, m, f in zip(scene.virtual_objects, meshes, out.first, strict=True)
    }
    for k, m in enumerate(meshes):
        n = np.asarray(m.normals, np.float64)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        p = np.asarray(m.vertices, np.float64)
        o, d = stratified_cosine_rays(p, n, rays, seed + k)
        hits = R.cast_rays(full, o, d)
        blocked = hits.valid & virtual[np.maximum(hits.shape_index, 0)]
        real = hits.valid & ~blocked
        out.V.append((1.0 - blocked.reshape(len(n), rays).mean(axis=1)).astype(np.float32))
        Y = sh9_basis(d) * blocked[:, None] * (np.pi / rays)
        out.hidden_sh.append(Y.reshape(len(n), rays, 9).sum(axis=1))
        target = np.zeros(int(blocked.sum()), int)
        shape_hit = hits.shape_index[blocked]
        for j, (tree, f) in trees.items():
            on = shape_hit == j
            if on.any():
                target[on] = f + tree.query(hits.position[blocked][on])[1]
        out.hit_target.append(target)
        for sel, names in ((blocked, "hit"), (real, "real")):
            getattr(out, f"{names}_vertex").append(np.flatnonzero(sel) // rays)
            getattr(out, f"{names}_position").append(hits.position[sel])
            getattr(out, f"{names}_normal").append(hits.normal[sel])
            getattr(out, f"{names}_albedo").append(rho_shape[hits.shape_index[sel]])
    return out


def _shape_albedo(scene, shape_id: str, surface_albedo: dict | None) -> list[float]:
    """The RGB albedo of a Mitsuba shape of :func:`_model_and_objects`: a virtual object's own,
    a real surface's from ``surface_albedo`` or its prior (grey 0.5 without one)."""

    if shape_id.startswith(MS.VIRTUAL_PREFIX):
        name = shape_id[len(MS.VIRTUAL_PREFIX) :]
        return list(next(o.albedo for o in scene.virtual_objects if o.name == name))
    if surface_albedo is not None and shape_id in surface_albedo:
        return list(surface_albedo[shape_id])
    s = next(s for s in scene.surfaces if s.name == shape_id)
    return list(s.albedo_prior) if s.albedo_prior else [0.5, 0.5, 0.5]


def object_self_visibility(scene, *, rays: int = 64, seed: int = 0) -> list[np.ndarray]:
    """Per virtual object, ``V`` ``(n_vertices,)`` float32 in [0, 1]
    (:func:`object_self_occlusion`)."""
    return object_self_occlusion(scene, rays=rays, seed=seed).V


def multi_bounce(V: np.ndarray, albedo) -> np.ndarray:
    """Visibility ``V`` ``(N,)`` → ``(N, 3)`` effective ambient factor with the light the
    occluding surface itself reflects (albedo ``ρ`` RGB): the fit of J. Jimenez, X. Wu,
    A. Pesce and A. Jarabo, "Practical real-time strategies for accurate indirect occlusion"
    (SIGGRAPH course 2016), ``max(V, ((a·V + b)·V + c)·V)`` with ``a = 2.0404ρ − 0.3324``,
    ``b = −4.7951ρ + 0.6417``, ``c = 2.7552ρ + 0.6903``; 1 at ``V = 1``, ≥ ``V``."""
    V = np.asarray(V, np.float64)[:, None]
    rho = np.asarray(albedo, np.float64).reshape(1, 3)
    a, b, c = 2.0404 * rho - 0.3324, -4.7951 * rho + 0.6417, 2.7552 * rho + 0.6903
    return np.clip(np.maximum(V, ((a * V + b) * V + c) * V), 0.0, 1.0)
