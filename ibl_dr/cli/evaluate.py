"""``ibl-dr evaluate``: the real-time augmented frame against a path-traced reference composite.

For each lighting state of a scene (several sun positions and a cloud over the sun, the
capture's sky): the camera frame path-traced by Mitsuba ``sunsky`` without the virtual objects,
1 % sensor noise (:func:`ibl_dr.evaluate.frames.cached_frame`); the augmented frame of
:class:`ibl_dr.augment.augmenter.Augmenter` (estimate → relight basis → probes → render →
composite); the reference by differential rendering (:mod:`ibl_dr.evaluate.differential`, its ratio
form :data:`FORM`; the additive form's figures beside it); and their differences:

- ΔE2000 of the display images (one exposure, the reference's), mean and 95th percentile, and
  the relative luminance error and RMSE, per region — ``object`` (virtual-object pixels off its
  silhouette), ``shadow`` (real pixels the reference darkens by ≥ 10 % or where an object blocks
  the sun, off the silhouette: defined by the reference alone, so a renderer that darkens more
  pixels does not dilute it), ``edges`` (the silhouette: the reference's pixel filter blends
  there, the rasteriser does not), ``rest``;
- ``Pa``, ``Pd`` against the true lighting of the state;
- probe irradiance at the object's vertices against Mitsuba's
  (:func:`ibl_dr.evaluate.metrics.secondary_irradiance_truth`);
- real-time milliseconds per frame (estimate + probes + render + composite) at a sun that has
  not moved; ``realtime_ms_sun_moved``: the state's first frame, which rebuilds the per-sun
  maps, shadow volumes and sun-sample shares, with its stages (``sun_maps``: the estimate and
  relight bases, most of it).

Writes ``evaluate.json`` (per-frame entries and a ``summary``) and per frame ``augmented.png``,
``reference.png``, ``delta_e.png`` and ``reference.exr`` into the output folder's subfolder
``folder`` (the label as an ASCII name, :func:`ibl_dr.core.io.portable_name`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.core.display import auto_exposure, to_display
from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import json_safe, portable_name, write_json_atomic, write_png
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import cache_dir, default_offline_dir
from ibl_dr.evaluate import differential as DF
from ibl_dr.evaluate.frames import cached_frame, true_lighting
from ibl_dr.evaluate.metrics import (
    delta_e2000,
    heat_map,
    region_mean,
    region_metrics,
    regions_of,
    secondary_irradiance_truth,
    vertex_sample,
)
from ibl_dr.evaluate.references import (
    FORM,
    FRAME_SPP,
    half_composites,
    reference_noise,
    reference_task,
)
from ibl_dr.evaluate.states import STATES
from ibl_dr.scene.spec import load_scene
from ibl_dr.sequence.folder import run_tasks


def evaluate_frame(aug, scene, label, when, state, out: Path, *, quick: bool, cache: Path,
                   reference=None):  # fmt: skip
    """One frame's entry (module docstring); writes its images under
    ``out/<portable_name(label)>``.
    ``reference``: the frame's :func:`reference_task` result, if made elsewhere."""

    truth = true_lighting(state)
    B = cached_frame(scene, label, state, spp=FRAME_SPP, cache=cache)
    t0 = time.perf_counter()
    warm = aug.frame(B, when)  # warm: the per-sun bases (timed apart)
    ms_sun_moved = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    a = aug.frame(B, when)
    ms_frame = 1e3 * (time.perf_counter() - t0)
    e = a.result.estimate
    if reference is None:
        reference = reference_task(state, scene_path=str(scene.file), quick=quick)
    ref_layer, pair = reference
    R = DF.composite(pair, B, form=FORM)
    k = auto_exposure(R)
    test8, ref8 = to_display(a.hdr, exposure=k), to_display(R, exposure=k)
    dE = delta_e2000(test8, ref8)
    regions = regions_of(ref_layer, a.layer, R, B)
    metrics = {name: region_metrics(a.hdr, R, dE, m) for name, m in regions.items()}
    R_add = DF.composite(pair, B, form="additive")
    dE_add = delta_e2000(test8, to_display(R_add, exposure=k))
    additive = {name: region_mean(dE_add, regions[name]) for name in ("object", "shadow")}
    floor = reference_noise(half_composites(pair, B), regions, k)
    ablation = _ablation(aug, a, B, R, ref8, k, regions)
    p, n = vertex_sample(scene, 64 if quick else 256)
    E_true, _ = secondary_irradiance_truth(scene, state, p, n, spp=512 if quick else 4096)
    E_probe = aug.volume.irradiance(p, n)
    lit_pts = np.all(E_true > 0, axis=1)  # vertices on the base face into the ground: no light
    d = out / portable_name(label)
    d.mkdir(parents=True, exist_ok=True)
    write_png(d / "augmented.png", test8)
    write_png(d / "reference.png", ref8)
    write_png(d / "delta_e.png", heat_map(dE, 5.0))
    write_exr(d / "reference.exr", R.astype(np.float32))
    Pa_err = e.Pa / truth["Pa"] - 1
    Pd_err = e.Pd / truth["Pd"] - 1 if state.sun_scale > 0 else None
    return {
        "label": label,
        "folder": d.name,
        "time": str(when),
        "sky": state.kind,
        "sun_scale": state.sun_scale,
        "sky_scale": state.sky_scale,
        "Pa": e.Pa,
        "Pd": e.Pd,
        "Pa_true": truth["Pa"],
        "Pd_true": truth["Pd"],
        "Pa_rel_error": float(np.abs(Pa_err).max()),
        "Pd_rel_error": None if Pd_err is None else float(np.abs(Pd_err).max()),
        "sun_visible": e.sun_visible,
        "regions": metrics,
        "probe_irradiance_rel_error": float(
            np.mean(np.abs(E_probe[lit_pts] - E_true[lit_pts]) / E_true[lit_pts])
        ),
        "probe_vertices": int(lit_pts.sum()),
        "reference_spp": pair.spp,
        "additive_reference": additive,
        "reference_noise_delta_e2000_object": floor["object"],
        "reference_noise_delta_e2000_shadow": floor["shadow"],
        "reference_rel_se": pair.rel_se,
        "plan": None if a.plan is None else a.plan.to_json(),
        "ablation": ablation,
        "realtime_ms": ms_frame,
        "realtime_ms_sun_moved": ms_sun_moved,
        "realtime_ms_stages_sun_moved": warm.ms,
        "realtime_ms_stages": a.ms,
    }


#: The planner's switchable effects (fields of :class:`ibl_dr.render.realtime.Lighting`).
EFFECTS = ("sun", "real_shadows", "virtual_shadows")


def _ablation(aug, a, B, R, ref8, exposure, regions) -> dict:
    """For each effect: mean ΔE2000 against the reference with it on and with it off (the
    rest as planned), over the object and shadow regions and wherever the two renders differ;
    ``added`` = off − on, and whether the planner kept it."""
    import dataclasses

    out = {}
    for eff in EFFECTS:
        imgs = {}
        for on in (True, False):
            lit = dataclasses.replace(a.lighting, **{eff: on})
            imgs[on] = aug.renderer.render(lit).composite(B.astype(np.float32))
        differ = np.any(np.abs(imgs[True] - imgs[False]) > 1e-6 * (1 + np.abs(R)), axis=-1)
        where = regions["object"] | regions["shadow"] | (differ & ~regions["edges"])
        dE = {
            on: float(delta_e2000(to_display(img, exposure=exposure), ref8)[where].mean())
            for on, img in imgs.items()
        }
        kept = bool(getattr(a.plan, eff)) if a.plan is not None else True
        out[eff] = {"kept": kept, "dE_on": dE[True], "dE_off": dE[False],
                    "added": dE[False] - dE[True]}  # fmt: skip
    return out


def _mean(entries, path):
    vals = []
    for e in entries:
        v = e
        for k in path:
            v = v.get(k) if isinstance(v, dict) else None
        if v is not None:
            vals.append(v)
    return float(np.mean(vals)) if vals else None


def run_evaluate(scene_path, out, *, offline=None, quick: bool = False, progress: bool = True,
                 workers=None, scheduler=None, supersample: int = 1,
                 sun_samples: int = 1):  # fmt: skip
    """Evaluate ``scene_path``'s states (:data:`STATES`; ``quick``: two states, fewer samples)
    into ``out``; returns the report (also ``out/evaluate.json``). ``workers`` / ``scheduler``:
    path-trace the references as Dask tasks first (:func:`reference_task`), on a local cluster
    of that many processes or on the cluster at that address; the results equal a serial
    run's. ``supersample``, ``sun_samples``: the renderer's (:class:`~ibl_dr.augment.augmenter.
    Augmenter`; 2 and 8 make the study's most accurate real-time row, ``ss2-soft8``)."""
    from tqdm import tqdm

    scene = load_scene(scene_path)
    if scene.name not in STATES:
        raise ValueError(
            f"evaluate: no lighting states for scene {scene.name!r}; known: {list(STATES)}"
        )
    offline = Path(offline) if offline else default_offline_dir(scene.name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    states = STATES[scene.name]
    if quick:
        states = [states[1], states[3]]
    cache = cache_dir("frames")
    t_start = time.perf_counter()
    entries = []
    todo = [(s.label, *s.state(scene)) for s in states]
    refs = [None] * len(todo)
    if workers or scheduler:
        refs = run_tasks(
            reference_task, [t[2] for t in todo], workers=workers, scheduler=scheduler,
            progress=progress, desc="references", scene_path=str(scene.file), quick=quick,
        )  # fmt: skip
    options = {"supersample": int(supersample), "sun_samples": int(sun_samples)}
    with Augmenter(scene, offline, **options) as aug:
        for (label, when, state), ref in tqdm(
            list(zip(todo, refs, strict=True)), disable=not progress, desc="evaluate"
        ):
            entries.append(
                evaluate_frame(
                    aug, scene, label, when, state, out, quick=quick, cache=cache, reference=ref
                )
            )
    abl = {}
    for eff in EFFECTS:
        for kept in (True, False):
            v = [f["ablation"][eff]["added"] for f in entries if f["ablation"][eff]["kept"] == kept]
            abl[f"{eff}_{'kept' if kept else 'dropped'}"] = {
                "frames": len(v),
                "added_delta_e2000_mean": float(np.mean(v)) if v else None,
            }
    summary = {
        "object_delta_e2000_mean": _mean(entries, ("regions", "object", "delta_e2000_mean")),
        "shadow_delta_e2000_mean": _mean(entries, ("regions", "shadow", "delta_e2000_mean")),
        "edges_delta_e2000_mean": _mean(entries, ("regions", "edges", "delta_e2000_mean")),
        "rest_delta_e2000_mean": _mean(entries, ("regions", "rest", "delta_e2000_mean")),
        "object_delta_e2000_mean_additive_reference": _mean(
            entries, ("additive_reference", "object")
        ),
        "shadow_delta_e2000_mean_additive_reference": _mean(
            entries, ("additive_reference", "shadow")
        ),
        "reference_noise_delta_e2000_object": _mean(
            entries, ("reference_noise_delta_e2000_object",)
        ),
        "reference_noise_delta_e2000_shadow": _mean(
            entries, ("reference_noise_delta_e2000_shadow",)
        ),
        "Pa_rel_error": _mean(entries, ("Pa_rel_error",)),
        "Pd_rel_error": _mean(entries, ("Pd_rel_error",)),
        "probe_irradiance_rel_error": _mean(entries, ("probe_irradiance_rel_error",)),
        "realtime_ms_per_frame": _mean(entries, ("realtime_ms",)),
        "realtime_ms_per_frame_sun_moved": _mean(entries, ("realtime_ms_sun_moved",)),
        "realtime_ms_sun_maps": _mean(entries, ("realtime_ms_stages_sun_moved", "sun_maps")),
        "ablation": abl,
    }
    report = {
        "scene": scene.name,
        "machine": one_line(),
        "quick": quick,
        "options": options,
        "seconds": time.perf_counter() - t_start,
        "frames": entries,
        "summary": summary,
    }
    report = json_safe(report)
    write_json_atomic(out / "evaluate.json", report)
    return report
