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
from ibl_dr.core.io import write_figure, write_text_atomic
from ibl_dr.core.machine import describe, one_line
from ibl_dr.core.paths import default_offline_dir
from ibl_dr.evaluate.metrics import mean_abs_rel_error, truth_albedo_envmap
from ibl_dr.offline import job as J
from ibl_dr.offline import transport as O
from ibl_dr.offline.capture import read_capture
from ibl_dr.offline.folder import (
    PROFILES,
    cache_key,
    cached_report,
    check_offline_dir,
    write_offline,
)
from ibl_dr.scene.spec import Scene, load_scene, probe_grid_coverage

log = logging.getLogger(__name__)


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


def _output_folder(scene: Scene, out: Path | None) -> Path:
    out = Path(out) if out else default_offline_dir(scene.name)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder (the offline maps' output)")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _truth(scene: Scene, H: int, W: int, P: dict) -> np.ndarray | None:
    """The true-albedo env map (evaluation only) when every surface has ``albedo_truth``."""
    if all(s.albedo_truth is not None for s in scene.surfaces):
        return truth_albedo_envmap(scene, H, W, spp=P["truth_spp"], passes=P["truth_passes"])
    return None


def _score_albedo(rep: dict, m: J.OfflineMaps, adam) -> None:
    """Add the errors against the true albedo ``m.truth`` to ``offline.json: albedo`` ``rep``."""
    truth, nv, rho, d = m.truth, m.naive, m.inverse_gi.rho, m.gb.env_diffuse
    ok = d & nv.reliable
    rep["naive"]["mean_abs_rel_error"] = mean_abs_rel_error(nv.rho, truth, ok)
    rel = np.abs(nv.rho - truth) / np.maximum(truth, 1e-3)
    rep["naive"]["median_abs_rel_error"] = float(np.median(rel[ok]))
    sh = ok & (m.shadows.env < 0.5)
    rep["naive"]["p90_abs_rel_error_in_shadow"] = (
        float(np.percentile(rel[sh], 90)) if sh.any() else None
    )
    rep["inverse_gi"]["mean_abs_rel_error"] = mean_abs_rel_error(rho, truth, d)
    rep["inverse_gi"]["history"] = m.inverse_gi.history
    if adam is not None:
        rep["inverse_gi_adam"] = {
            "mean_abs_rel_error": mean_abs_rel_error(adam.rho, truth, d),
            "seconds": round(adam.seconds, 3),
            "iterations": adam.iterations,
            "history": adam.history,
        }


def _maps(scene, L, P: dict, st: _Steps, *, compare_adam: bool):
    """Every step of the job, timed by ``st``: ``(maps, sun, Pd, report sections, adam)``."""
    H, W = L.shape[:2]
    mscene = O.real_scene(scene)
    variant = backend.active_variant()
    gb = st("gbuffers", lambda: J.gbuffers(scene, mscene, H, W))
    sun = st("sun", lambda: J.capture_sun(scene, L))
    J.check_daylight(scene, sun)
    sky = st("sky", lambda: J.sky(scene, L, gb, sun))
    sh = st("shadow", lambda: J.shadows(scene, mscene, gb, sun.l, disc_rays=P["disc_rays"]))
    rays = max(16, P["c_fast_rays"])
    V_uniform = O.sky_visibility(mscene, gb.env, rays=rays)
    pd = J.sun_irradiance(scene, mscene, L, gb, sun, sky, sh, rays=rays)
    nv = st("albedo_naive", lambda: J.albedo_naive(L, gb, sky, sh, pd, V_uniform[..., 0]))
    truth = _truth(scene, H, W, P)
    common = J.inverse_gi_inputs(gb, sky, sun, pd, nv, P, truth)
    inv = st("albedo_inverse_gi", lambda: J.albedo_inverse_gi(scene, L, gb, sh, common, P))
    adam = J.albedo_inverse_gi_adam(scene, L, gb, common) if compare_adam else None
    means = J.surface_means(scene, gb, inv)
    cw = st("sky_weight", lambda: J.sky_weights(scene, mscene, gb, means, sky, P))
    bounce = st("sun_bounce", lambda: J.sun_bounce(scene, gb, means, sun.l, sh, P))
    nm = st("normals", lambda: J.normals(scene, gb))
    tex = st("albedo_textures", lambda: J.albedo_textures(scene, gb, inv.rho, means,
                                                           P["texture_size"]))  # fmt: skip
    st.close()
    cam = J.camera_albedo(scene, gb, inv.rho, means)
    maps = J.OfflineMaps(L, gb, sky, sh, nv, inv, cw, bounce, nm, cam, truth, tex)
    albedo = J.albedo_json(gb, nv, inv, means)
    albedo["textures"] = {t.name: {"uv_source": t.uv_source, "size": t.albedo.shape[0],
                                   "seen_fraction": float(t.seen.sum() / max(t.covered.sum(), 1))}
                          for t in tex}  # fmt: skip
    if truth is not None:
        _score_albedo(albedo, maps, adam)
    sections = {
        "variant": variant,
        "sky": sky.to_json(),
        "sun": J.sun_json(sun, pd),
        "albedo": albedo,
        "sky_weight": cw.to_json(),
        "sun_bounce": bounce.to_json(gb, P),
        "normals": nm.to_json(),
    }
    return maps, sections, adam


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
    out = _output_folder(scene, out)
    key = cache_key(scene, profile)
    if use_cache and (prev := cached_report(out, key)) is not None:
        return prev
    st = _Steps(progress, total=11)
    cap = st("read_capture", lambda: read_capture(scene))
    L = cap.L.astype(np.float64)
    maps, sec, adam = _maps(scene, L, P, st, compare_adam=compare_adam)
    outputs = J.write_maps(out, maps, title=f"{scene.name}: offline maps ({profile})")
    report = {
        "scene": scene.name,
        "profile": profile,
        "cache_key": key,
        "variant": sec.pop("variant"),
        "settings": P,
        "virtual_vertices_outside_probe_grid": outside_grid,
        **sec,
        "timings_s": st.timings,
        "capture": cap.to_json(),
        "outputs": outputs,
        "cached": False,
        "machine": describe(),
    }
    report = write_offline(out, report)
    if results_dir is not None and maps.truth is not None:
        _write_convergence(
            results_dir,
            scene.name,
            maps.inverse_gi.history,
            adam.history if adam is not None else None,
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
    from the current scene and package (:func:`ibl_dr.offline.folder.check_offline_dir`), else
    (re)made by :func:`run_offline` with ``profile``."""

    out = Path(out)
    try:
        check_offline_dir(scene, out)
    except (FileNotFoundError, ValueError):
        run_offline(scene.root, out, profile=profile, progress=False)
    return out


def command(args) -> int:
    """``ibl-dr offline``: run (or reuse) the offline maps; print ``offline.json``'s summary."""
    rep = run_offline(
        Path(args.scene),
        Path(args.out) if args.out else None,
        profile="quick" if args.quick else (args.profile or "full"),
        progress=not args.quiet,
        use_cache=not args.no_cache,
        results_dir=Path(args.results) if args.results else None,
        compare_adam=args.compare_adam,
    )
    keys = ("scene", "profile", "cached", "sun", "sky", "albedo", "sky_weight", "normals",
            "timings_s")  # fmt: skip
    short = {k: rep[k] for k in keys if k in rep}
    if "albedo" in short:  # the per-iteration curves stay in offline.json
        short["albedo"] = {
            m: {k: v for k, v in r.items() if k != "history"} for m, r in short["albedo"].items()
        }
    print(json.dumps(short, indent=2))
    return 0
