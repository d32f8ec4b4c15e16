"""``ibl-dr offline SCENE``: every offline map of a scene (Jensen et al. 2006, sec. 4, and ours).

Steps, each timed (``timings_s.<step>`` in ``offline.json``) and cached by a key of its inputs:

1. ``gbuffers`` — env-map and camera G-buffers by Mitsuba ray casting; footprint depth range.
2. ``sun`` — solar position at the capture time; the sun detected in the capture (direction,
   clipped?, irradiance Pd); when it is clipped, Pd from the capture's lit and shadowed texels.
3. ``sky`` — the sky with the sun removed, completed where the scene hides it (fitted
   Hosek–Wilkie), its horizontal irradiance Pa and its normalised shape.
4. ``shadow`` — sun visibility s(l): binary (the paper's) and fractional, env map and camera.
5. ``albedo_naive`` — the paper's division; ``albedo_inverse_gi`` — inverse GI with Dr.Jit.
6. ``sky_weight`` — sky visibility (no interreflection), c path-traced (reference) and fast,
   for the uniform dome (the paper's) and for the capture's own sky shape.
7. ``sun_bounce`` — the sun-bounce basis b(l).
8. ``normals`` — the paper's two-pass OpenGL normal map, checked against the ray-cast normals.

Outputs (EXR unless noted) go to ``DIR`` (default ``results/offline/<scene>``); ground-truth
scores appear only when the scene has ``albedo_truth``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from ibl_dr.core import backend
from ibl_dr.core.display import contact_sheet, normals_to_display, to_display
from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import write_figure, write_json_atomic, write_png, write_text_atomic
from ibl_dr.core.machine import describe, one_line
from ibl_dr.core.paths import default_offline_dir
from ibl_dr.evaluate.metrics import mean_abs_rel_error, truth_albedo_envmap
from ibl_dr.offline import transport as O
from ibl_dr.offline.albedo import inverse_gi, naive_albedo
from ibl_dr.offline.capture import read_capture
from ibl_dr.offline.capture_sun import detect_sun, remove_sun
from ibl_dr.offline.filters import EdgeAwareFilter
from ibl_dr.offline.folder import PROFILES, cache_key, check_offline_dir
from ibl_dr.offline.normals import two_pass_normal_envmap
from ibl_dr.offline.sky import (
    TURBIDITIES,
    complete_sky,
    fit_sky,
    horizontal_sky_irradiance,
    seen_sky_fraction,
)
from ibl_dr.scene.spec import Scene, load_scene, probe_grid_coverage
from ibl_dr.scene.sun import sun_position

log = logging.getLogger(__name__)

# the maps the per-frame pipeline reads exactly as "full"; only the ground truths that score
# them (path-traced sky weights, the true-albedo env map) at fewer samples


def pd_from_shadows(L, *, s, n_dot_l, c, Pa, surface_id, mask, min_texels=200):
    """Sun irradiance Pd (RGB) from lit and shadowed texels of the same surface, for a capture
    whose sun is clipped: per surface, least squares of ``L = α·c·Pa + β·s·max(n·l, 0)`` over
    its texels (α = ρ̄/π, β = ρ̄·Pd/π), ``Pd = β/α``; the surface with the most lit *and*
    shadowed texels wins. Interreflection read as sky makes this an underestimate."""
    best = None
    for k in np.unique(surface_id[mask]):
        sel = mask & (surface_id == k)
        lit = sel & (s > 0.99) & (n_dot_l > 0.2)
        shd = sel & (s < 0.01)
        n_min = min(int(lit.sum()), int(shd.sum()))
        if n_min < min_texels or (best and n_min <= best[0]):
            continue
        use = lit | shd
        X = np.stack([np.ones(use.sum()), (s * np.maximum(n_dot_l, 0))[use]], axis=1)
        Pd = np.empty(3)
        for ch in range(3):
            A = X * np.stack([c[use, ch] * Pa[ch], np.ones(use.sum())], axis=1)
            coef, *_ = np.linalg.lstsq(A, L[use, ch], rcond=None)
            Pd[ch] = coef[1] / coef[0] if coef[0] > 0 else np.nan
        best = (n_min, int(k), Pd)
    if best is None or not np.all(np.isfinite(best[2])):
        return None, None
    return np.maximum(best[2], 0.0), best[1]


class _Steps:
    def __init__(self, progress: bool, total: int):
        from tqdm import tqdm

        self.timings: dict[str, float] = {}
        self.bar = tqdm(total=total, desc="offline", unit="step", disable=not progress)

    def __call__(self, name, fn):
        self.bar.set_postfix_str(name)
        t0 = time.perf_counter()
        r = fn()
        self.timings[name] = round(time.perf_counter() - t0, 3)
        self.bar.update()
        return r

    def close(self):
        self.bar.close()


def _save(out: Path, name: str, img: np.ndarray) -> None:
    write_exr(out / f"{name}.exr", np.nan_to_num(np.asarray(img, np.float32), nan=0.0))


def run_offline(
    scene_path: Path,
    out: Path | None = None,
    *,
    profile: str = "full",
    progress: bool = True,
    use_cache: bool = True,
    results_dir: Path | None = None,
    compare_adam: bool = False,
) -> dict:
    """Compute and write every offline map of a scene; returns the ``offline.json`` dict.

    ``compare_adam``: also run the ``prb`` + Adam inverse GI with the same inputs and time
    budget, and report its error curve beside the default (ratio) one."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}: choose {', '.join(PROFILES)}")
    P = PROFILES[profile]
    scene = load_scene(scene_path)
    outside_grid = probe_grid_coverage(scene)  # an object beyond the probe grid is an error
    out = Path(out) if out else default_offline_dir(scene.name)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder (the offline maps' output)")
    out.mkdir(parents=True, exist_ok=True)
    key = cache_key(scene, profile)
    cached = out / "offline.json"
    if use_cache and cached.is_file():
        prev = json.loads(cached.read_text())
        if prev.get("cache_key") == key and all((out / f).is_file() for f in prev["outputs"]):
            prev["cached"] = True
            return prev
    st = _Steps(progress, total=10)
    report: dict = {
        "scene": scene.name,
        "profile": profile,
        "cache_key": key,
        "variant": None,
        "settings": P,
        "virtual_vertices_outside_probe_grid": outside_grid,
    }

    L, pix = st("read_capture", lambda: read_capture(scene))
    L = L.astype(np.float64)
    H, W = L.shape[:2]
    mscene = O.real_scene(scene)
    report["variant"] = backend.active_variant()

    def gbuffers():
        g = O.envmap_gbuffer(scene, height=H, width=W, mscene=mscene)
        gc = O.camera_gbuffer(scene, mscene=mscene)
        near, far = O.footprint_distance_range(scene, height=H, width=W, mscene=mscene)
        return g, gc, near, far

    g, gc, _near, far = st("gbuffers", gbuffers)
    diffuse = np.array([s.diffuse for s in scene.surfaces] + [False])
    env_diffuse = (~g.sky) & diffuse[g.surface_id]
    cam_diffuse = (~gc.sky) & diffuse[gc.surface_id]

    # ---- sun
    def sun():
        sp = sun_position(scene.site, scene.capture.time)
        det = detect_sun(L.astype(np.float32), name=str(scene.capture.file))
        return sp, det

    sp, det = st("sun", sun)
    if not sp.above_horizon:
        raise ValueError(
            f"{scene.file}: the sun is below the horizon at the capture time "
            f"(elevation {sp.elevation_deg:.2f}°); offline maps need a daylight "
            "capture"
        )
    l = sp.direction
    sun_rep = {
        "model_direction": l.tolist(),
        "model_elevation_deg": sp.elevation_deg,
        "model_azimuth_deg": sp.azimuth_deg,
        "detection": det.to_json(),
    }
    if det.sun_visible and det.direction is not None:
        sun_rep["detection_vs_model_deg"] = float(
            np.degrees(np.arccos(np.clip(det.direction @ l, -1, 1)))
        )

    # ---- sky
    def sky():
        L_nosun = remove_sun(L, det) if det.sun_visible else L.copy()
        if not np.any(L_nosun[g.sky] > 0):
            raise ValueError(
                f"{scene.capture.file}: every sky texel of the capture is 0: no skylight to fit "
                "(a black or unexposed capture?)"
            )
        try:
            fit = fit_sky(L_nosun, g.sky, l)
        except ValueError as e:
            raise ValueError(f"{scene.capture.file}: {e}") from e
        L_sky = complete_sky(L_nosun, g.sky, fit)
        Pa = horizontal_sky_irradiance(L_sky)
        return L_nosun, fit, L_sky, Pa

    L_nosun, fit, L_sky, Pa = st("sky", sky)
    shape = L_sky / Pa
    report["sky"] = {
        "Pa": Pa.tolist(),
        "fit_turbidity": fit.turbidity,
        "fit_scale": fit.scale.tolist(),
        "fit_log_rms": fit.log_rms,
        "fit_texels": fit.n_texels,
        "fit_at_grid_edge": fit.turbidity in (TURBIDITIES[0], TURBIDITIES[-1]),
        "completion": "model × per-elevation median ratio of the seen sky",
        "completion_log_rms": fit.completion_log_rms,
        # the per-frame sky: the measurement at the capture's sun, carried to others
        # (ibl_dr.offline.sky.SkyShapeSource); the fit completes the hidden sky
        "source": "measured",
        "seen_fraction": seen_sky_fraction(g.sky, L_sky),
    }

    # ---- shadow maps
    def shadows():
        return (
            O.shadow_map(mscene, g, l),
            O.shadow_map(mscene, g, l, disc_rays=P["disc_rays"]),
            O.shadow_map(mscene, gc, l),
            O.shadow_map(mscene, gc, l, disc_rays=P["disc_rays"]),
            O.footprint_sun_visibility(scene, l, height=H, width=W, mscene=mscene),
        )

    s_env, s_env_frac, s_cam, s_cam_frac, s_env_foot = st("shadow", shadows)
    ndl = np.where(g.sky, 0.0, g.normal @ l)

    # ---- naive albedo (the paper's) — also gives Pd when the sun is clipped
    V_uniform = O.sky_visibility(mscene, g, rays=max(16, P["c_fast_rays"]))
    if det.sun_visible and not det.clipped and det.irradiance is not None:
        Pd, pd_source = np.asarray(det.irradiance, dtype=np.float64), "capture sun disc"
    else:
        V_shape = O.sky_visibility(mscene, g, sky_shape=shape, rays=max(16, P["c_fast_rays"]))
        Pd, k = pd_from_shadows(
            L, s=s_env, n_dot_l=ndl, c=V_shape, Pa=Pa, surface_id=g.surface_id, mask=env_diffuse
        )
        pd_source = (
            f"lit/shadowed texels of {scene.surfaces[k].name}" if Pd is not None else "unavailable"
        )
        if Pd is None:
            Pd = np.zeros(3)
    sun_rep.update(Pd=Pd.tolist(), Pd_source=pd_source, clipped=bool(det.clipped))
    report["sun"] = sun_rep

    nv = st(
        "albedo_naive",
        lambda: naive_albedo(
            L, c=V_uniform[..., 0], s=s_env, n_dot_l=ndl, Pa=Pa, Pd=Pd, valid=env_diffuse
        ),
    )

    # ---- ground truth (evaluation only)
    truth = None
    if all(s.albedo_truth is not None for s in scene.surfaces):
        truth = truth_albedo_envmap(scene, H, W, spp=P["truth_spp"], passes=P["truth_passes"])

    # ---- inverse GI
    common = dict(
        fit_mask=~g.sky,
        score_mask=env_diffuse,
        rho_init=nv.rho,
        L_sky=np.maximum(L_sky, 0).astype(np.float32),
        sun=(l, Pd),
        time_budget_s=P["inverse_budget_s"],
        truth=truth,
        # the captures are path-traced to depth 12: at depth 4 the shadowed texels lose their
        # 3rd+ bounces and come out 7–12 % too bright in R (red brick) in the courtyard
        max_depth=P["inverse_max_depth"],
    )
    inv = st(
        "albedo_inverse_gi",
        lambda: inverse_gi(
            scene,
            L,
            g,
            sun_visibility=s_env_foot,
            method="ratio",
            spp=P["inverse_spp"],
            iterations=P["inverse_iterations"],
            **common,
        ),
    )
    adam = None
    if compare_adam:
        adam = inverse_gi(scene, L, g, method="adam", spp=8, iterations=200, lr=0.15, **common)
    rho = inv.rho
    alb_means = O.surface_albedo_means(
        scene, g, np.where(env_diffuse[..., None] | ~g.sky[..., None], rho, np.nan)
    )
    albedo_rep = {
        "naive": {"unreliable_texels": int((env_diffuse & ~nv.reliable).sum())},
        "inverse_gi": {
            "seconds": round(inv.seconds, 3),
            "iterations": inv.iterations,
            "method": inv.method,
            "clipped_at_1_texels": inv.clipped_at_1,
            "unlit_texels": inv.unlit,
            "unseen_surfaces": inv.unseen,
            "surface_mean": alb_means,
        },
    }
    if truth is not None:
        ok = env_diffuse & nv.reliable
        albedo_rep["naive"]["mean_abs_rel_error"] = mean_abs_rel_error(nv.rho, truth, ok)
        rel = np.abs(nv.rho - truth) / np.maximum(truth, 1e-3)
        albedo_rep["naive"]["median_abs_rel_error"] = float(np.median(rel[ok]))
        sh = ok & (s_env < 0.5)
        albedo_rep["naive"]["p90_abs_rel_error_in_shadow"] = (
            float(np.percentile(rel[sh], 90)) if sh.any() else None
        )
        albedo_rep["inverse_gi"]["mean_abs_rel_error"] = mean_abs_rel_error(rho, truth, env_diffuse)
        albedo_rep["inverse_gi"]["history"] = inv.history
        if adam is not None:
            albedo_rep["inverse_gi_adam"] = {
                "mean_abs_rel_error": mean_abs_rel_error(adam.rho, truth, env_diffuse),
                "seconds": round(adam.seconds, 3),
                "iterations": adam.iterations,
                "history": adam.history,
            }
    report["albedo"] = albedo_rep

    # ---- sky weight
    def sky_weight():
        r = {}
        env_filter = EdgeAwareFilter.for_gbuffer(g)  # one guide for every env-map c estimate
        for name, shp in (("uniform", None), ("sky_shape", shape)):
            t0 = time.perf_counter()
            V = O.sky_visibility(mscene, g, sky_shape=shp, rays=P["c_fast_rays"] * 4)
            tV = time.perf_counter() - t0
            t0 = time.perf_counter()
            c_gt, c_se = O.sky_weight_path_traced(
                scene, g, alb_means, sky_shape=shp, spp=P["c_gt_spp"]
            )
            c_gt_s = env_filter(c_gt)
            t_gt = time.perf_counter() - t0
            t0 = time.perf_counter()
            c_fast, c_cam = O.sky_weight_fast(
                mscene,
                scene,
                g,
                far,
                alb_means,
                sky_shape=shp,
                rays=P["c_fast_rays"],
                query=gc,
                query_rays=P["c_fast_rays"],
                visibility=V,
                env_filter=env_filter,
            )
            t_fast = time.perf_counter() - t0 + tV  # the fast method includes its visibility
            m = ~g.sky
            r[name] = dict(
                V=V,
                gt=c_gt_s,
                gt_raw=c_gt,
                fast=c_fast,
                camera=c_cam,
                stats={
                    "visibility_seconds": round(tV, 3),
                    "gt_seconds": round(t_gt, 3),
                    "fast_seconds": round(t_fast, 3),
                    "gt_spp": P["c_gt_spp"],
                    "gt_standard_error_mean": float(c_se[m].mean()),
                    "fast_vs_gt_mean_abs_error": float(np.abs(c_fast - c_gt_s)[m].mean()),
                    "fast_vs_gt_raw_mean_abs_error": float(np.abs(c_fast - c_gt)[m].mean()),
                    "visibility_vs_gt_mean_abs_error": float(np.abs(V - c_gt_s)[m].mean()),
                    "mean_c": float(c_gt_s[m].mean()),
                    "mean_visibility": float(V[m].mean()),
                },
            )
        return r

    cw = st("sky_weight", sky_weight)
    report["sky_weight"] = {k: v["stats"] for k, v in cw.items()}
    report["sky_weight"]["fast_vs_gt_mean_abs_error"] = cw["uniform"]["stats"][
        "fast_vs_gt_mean_abs_error"
    ]

    # ---- sun bounce basis
    def bounce():
        b, se = O.sun_bounce_basis(scene, g, alb_means, l, spp=P["b_spp"])
        b_s = EdgeAwareFilter.for_gbuffer(g, s=s_env_frac)(b)
        bc, _ = O.sun_bounce_basis(scene, gc, alb_means, l, spp=P["b_camera_spp"], seed=5)
        bc_s = EdgeAwareFilter.for_gbuffer(gc, s=s_cam_frac)(bc)
        return b_s, bc_s, float(se[~g.sky].mean())

    b_env, b_cam, b_se = st("sun_bounce", bounce)
    m = ~g.sky
    report["sun_bounce"] = {
        "mean_env": float(b_env[m].mean()),
        "standard_error_raw": b_se,
        "spp": P["b_spp"],
    }

    # ---- normals, the paper's way
    def normals():

        nm = two_pass_normal_envmap(scene, H, W)
        ok = O.non_edge_mask(np.where(g.sky, -1, g.surface_id)) & ~g.sky
        a, b = nm.normal[ok].astype(np.float64), g.normal[ok].astype(np.float64)
        ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, 1)))
        return nm, float(ang.mean()), float(ok.mean())

    nm, ang_mean, frac = st("normals", normals)
    report["normals"] = {
        "two_pass_mean_angle_deg": ang_mean,
        "non_edge_fraction": frac,
        "two_pass_seconds": round(nm.seconds, 3),
    }
    st.close()

    # ---- camera maps (for estimation): albedo, c, s, b, normals, diffuse mask
    fallback = np.array([alb_means[s.name] for s in scene.surfaces])
    rho_filled = np.where(np.isfinite(rho), rho, fallback[np.maximum(g.surface_id, 0)])
    rho_cam = O.lookup_envmap_at(scene, gc, rho_filled, far, fallback)

    outputs = {
        "capture_sky_only": L_nosun,
        "sky_completed": L_sky,
        "envmap_position": np.nan_to_num(g.position),
        "envmap_normal": g.normal,
        "envmap_normal_two_pass": nm.normal,
        "envmap_distance": np.where(g.sky, 0, g.distance),
        "envmap_surface_id": g.surface_id.astype(np.float32),
        "envmap_shadow": s_env,
        "envmap_shadow_fractional": s_env_frac,
        "envmap_shadow_footprint": s_env_foot,
        "albedo_naive": np.where(nv.reliable[..., None], nv.rho, 0.0),
        "albedo_inverse_gi": np.nan_to_num(rho),
        "sky_visibility": cw["uniform"]["V"],
        "sky_weight_gt": cw["uniform"]["gt"],
        "sky_weight_fast": cw["uniform"]["fast"],
        "sky_weight_shape_gt": cw["sky_shape"]["gt"],
        "sky_weight_shape_fast": cw["sky_shape"]["fast"],
        "sun_bounce": b_env,
        "camera_position": np.nan_to_num(gc.position),
        "camera_normal": gc.normal,
        "camera_surface_id": gc.surface_id.astype(np.float32),
        "camera_diffuse": cam_diffuse.astype(np.float32),
        "camera_albedo": rho_cam,
        "camera_sky_weight": cw["uniform"]["camera"],
        "camera_sky_weight_shape": cw["sky_shape"]["camera"],
        "camera_shadow": s_cam,
        "camera_shadow_fractional": s_cam_frac,
        "camera_sun_bounce": b_cam,
    }
    if truth is not None:
        outputs["albedo_truth"] = truth
    for name, img in outputs.items():
        _save(out, name, img)

    contact_sheet(
        out / "contact_sheet.png",
        [
            ("capture", to_display(L)),
            ("sky only, completed", to_display(L_sky)),
            ("albedo: naive", to_display(np.nan_to_num(nv.rho), exposure=1.0)),
            ("albedo: inverse GI", to_display(np.nan_to_num(rho), exposure=1.0)),
            ("sky weight c (path traced)", cw["uniform"]["gt"][..., 1]),
            ("sky weight c (fast)", cw["uniform"]["fast"][..., 1]),
            ("shadow s(l)", s_env),
            ("sun bounce b(l)", b_env[..., 1]),
            ("normals (two-pass GL)", normals_to_display(nm.normal)),
        ],
        title=f"{scene.name}: offline maps ({profile})",
    )
    write_png(out / "camera_albedo.png", to_display(rho_cam, exposure=1.0))
    report["timings_s"] = st.timings
    report["capture"] = {"negative_values_repaired": pix.n_negative, "shape": [H, W]}
    report["outputs"] = sorted(
        p.name for p in out.iterdir() if p.suffix in (".exr", ".png") and not p.name.startswith(".")
    )
    report["cached"] = False

    report["machine"] = describe()
    write_json_atomic(out / "offline.json", report)
    if results_dir is not None and truth is not None:
        _write_convergence(
            results_dir, scene.name, inv.history, adam.history if adam is not None else None
        )
    return report


def _write_convergence(
    results_dir: Path, name: str, history: list, adam: list | None = None
) -> None:

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results_dir.mkdir(parents=True, exist_ok=True)
    rows = ["method,iteration,seconds,mean_abs_rel_error"]
    for method, hist in (("ratio", history), ("adam", adam or [])):
        rows += [
            f"{method},{h['iteration']},{h['seconds']},{h.get('mean_abs_rel_error', '')}"
            for h in hist
        ]
    write_text_atomic(results_dir / f"albedo_convergence_{name}.csv", "\n".join(rows) + "\n")
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    for method, hist, style in (
        ("inverse radiosity (ratio)", history, "o-"),
        ("prb + Adam", adam or [], "s--"),
    ):
        if not hist:
            continue
        err = [100 * h.get("mean_abs_rel_error", np.nan) for h in hist]
        ax[0].plot([h["iteration"] for h in hist], err, style, label=method, ms=3)
        ax[1].plot([h["seconds"] for h in hist], err, style, label=method, ms=3)
    for a, lab in ((ax[0], "iteration"), (ax[1], "seconds")):
        a.axhline(2.0, color="grey", ls="--", lw=1)
        a.set_xlabel(lab)
        a.set_ylabel("mean |Δρ|/ρ (%)")
        a.set_yscale("log")
    ax[0].legend(fontsize=8)
    fig.suptitle(f"{name}: albedo error vs truth (2 % goal dashed) — {one_line()}", fontsize=8)
    fig.tight_layout()
    write_figure(results_dir / f"albedo_convergence_{name}.png", fig)


def ensure_offline(scene: Scene, out: Path, *, profile: str = "full") -> Path:
    """``out`` holding this scene's current offline maps: as they are when complete and made
    from the current scene and package (:func:`ibl_dr.perframe.estimator.check_offline_dir`), else
    (re)made by :func:`run_offline` with ``profile``."""

    out = Path(out)
    try:
        check_offline_dir(scene, out)
    except (FileNotFoundError, ValueError):
        run_offline(scene.root, out, profile=profile, progress=False)
    return out
