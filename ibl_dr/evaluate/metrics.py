"""Evaluation against ground truth (the only module, with capture synthesis, that reads the
scenes' ``albedo_truth``)."""

from __future__ import annotations

import numpy as np

from ibl_dr.core.display import luminance
from ibl_dr.evaluate.frames import true_lighting
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.mitsuba.build import sun_emitter_dict
from ibl_dr.offline.transport import non_edge_mask
from ibl_dr.scene.spec import Scene, virtual_mesh


def truth_albedo_envmap(
    scene: Scene, height: int, width: int, *, spp: int = 1024, passes: int = 4
) -> np.ndarray:
    """Ground-truth albedo env map ``(H, W, 3)``: the true albedo averaged over each texel's
    footprint (Mitsuba ``aov`` albedo through the equirect sensor, box filter, ``spp × passes``
    samples — the textures vary within a footprint, so fewer leave ~1 % noise); 0 on sky."""
    ms = MS.build(
        scene,
        sensors={
            "capture": R.equirect_sensor_dict(scene.capture.position_m, height, width, spp=spp)
        },
        integrator={"type": "aov", "aovs": "albedo:albedo"},
    )
    return R.render(ms, spp=spp, passes=passes, seed=11).astype(np.float64)


def mean_abs_rel_error(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """Mean over ``mask`` texels and channels of ``|est − truth| / truth``."""
    e, t = estimate[mask], truth[mask]
    return float(np.mean(np.abs(e - t) / np.maximum(t, 1e-3)))


def secondary_irradiance_truth(
    scene: Scene, state, points: np.ndarray, normals: np.ndarray, *, spp: int = 1024, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth irradiance ``(N, 3)`` (and standard error) at ``points`` for ``normals`` of
    the light an irradiance probe holds: the sky and the sun and sky reflected by the real scene
    (true albedo, no virtual objects), the direct sun excluded.

    Two Mitsuba path-traced hemisphere integrals (emitter sampling plus cosine rays, not the
    ``irradiancemeter``, which misses the sun's bounce): the ``sunsky`` sky alone, plus
    ``Pd ×`` the interreflection of a ``directional`` sun of unit irradiance — a hemisphere ray
    never hits a delta light, so the direct sun stays out. ``state``: a
    :class:`ibl_dr.evaluate.frames.SkyState`; ``Pd`` from
    :func:`ibl_dr.evaluate.frames.true_lighting`."""

    sky_scene = MS.build(scene, emitter=state.emitter(sun=False))
    E, se = R.hemisphere_irradiance(sky_scene, points, normals, spp=spp, seed=seed)
    if state.sun_scale > 0:
        Pd = true_lighting(state)["Pd"]
        sun_scene = MS.build(scene, emitter=sun_emitter_dict(np.asarray(state.l), (1.0, 1.0, 1.0)))
        Eb, seb = R.hemisphere_irradiance(sun_scene, points, normals, spp=spp, seed=seed + 1)
        E = E + Pd * Eb
        se = np.sqrt(se**2 + (Pd * seb) ** 2)
    return E, se


# --------------------------------------------------------------------------- image metrics


def delta_e2000(a_srgb8: np.ndarray, b_srgb8: np.ndarray) -> np.ndarray:
    """CIEDE2000 colour difference ``(H, W)`` of two 8-bit sRGB display images ``(H, W, 3)``
    (colour-science: sRGB → XYZ (D65) → CIE L*a*b* → ``delta_E(method="CIE 2000")``)."""
    import colour

    def lab(x):
        return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.asarray(x, dtype=np.float64) / 255.0))

    return np.asarray(colour.delta_E(lab(a_srgb8), lab(b_srgb8), method="CIE 2000"))


def region_metrics(test: np.ndarray, ref: np.ndarray, dE: np.ndarray, mask: np.ndarray) -> dict:
    """Over ``mask`` pixels: mean and 95th percentile ΔE2000 (``dE`` ``(H, W)``), the mean
    relative error of the linear radiance (luminance), the RMSE relative to the reference's mean
    luminance, and the pixel count; ``None`` values for an empty region."""

    n = int(np.count_nonzero(mask))
    if n == 0:
        return {"pixels": 0, "delta_e2000_mean": None, "delta_e2000_p95": None,
                "rel_error_mean": None, "rmse_rel": None}  # fmt: skip
    Yt, Yr = luminance(test[mask]), luminance(ref[mask])
    return {
        "pixels": n,
        "delta_e2000_mean": float(dE[mask].mean()),
        "delta_e2000_p95": float(np.percentile(dE[mask], 95)),
        "rel_error_mean": float(np.mean(np.abs(Yt - Yr) / np.maximum(Yr, 1e-6))),
        "rmse_rel": float(np.sqrt(np.mean((Yt - Yr) ** 2)) / max(float(Yr.mean()), 1e-12)),
    }


def region_mean(x: np.ndarray, m: np.ndarray) -> float | None:
    return float(x[m].mean()) if m.any() else None


def regions_of(ref_layer, res, R, B):
    """Boolean ``(H, W)`` masks of the metric regions (module docstring)."""

    interior = non_edge_mask(ref_layer.labels)
    interior[:, [0, -1]] = interior[[0, -1], :] = False
    obj = ref_layer.virtual | res.coverage
    darker_ref = np.all(R < 0.9 * B, axis=-1) & ~obj
    shade = (darker_ref | ref_layer.shadow_on_real) & ~obj  # the reference's, not ours
    edges = ~interior & (obj | shade)
    obj_i = ref_layer.virtual & res.coverage & interior
    shade_i = shade & interior
    rest = ~(obj_i | shade_i | edges)
    return {"object": obj_i, "shadow": shade_i, "edges": edges, "rest": rest}


def vertex_sample(scene, n: int, seed: int = 0):

    pts, nrm = [], []
    for v in scene.virtual_objects:
        m = virtual_mesh(v)
        pts.append(m.vertices)
        nrm.append(m.normals)
    p, q = np.concatenate(pts), np.concatenate(nrm)
    k = np.random.default_rng(seed).choice(len(p), size=min(n, len(p)), replace=False)
    q = q[k] / np.linalg.norm(q[k], axis=1, keepdims=True)
    return p[k] + 1e-3 * q, q


def heat_map(x: np.ndarray, vmax: float) -> np.ndarray:
    """8-bit RGB heat map of ``x`` over ``[0, vmax]`` (matplotlib ``magma``)."""
    from matplotlib import colormaps

    return (colormaps["magma"](np.clip(x / vmax, 0, 1))[..., :3] * 255).astype(np.uint8)
