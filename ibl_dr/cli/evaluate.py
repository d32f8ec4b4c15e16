"""``ibl-dr evaluate``: the real-time augmented frame against a path-traced reference composite.

For each lighting state of a scene (:data:`ibl_dr.evaluate.states.STATES`): the camera frame
path-traced by Mitsuba without the virtual objects (:func:`ibl_dr.evaluate.frames.cached_frame`);
the augmented frame of :class:`ibl_dr.augment.augmenter.Augmenter`; the reference by differential
rendering (Debevec 1998, :mod:`ibl_dr.evaluate.differential`); and their differences
(:func:`ibl_dr.evaluate.score.score_frame`): ΔE2000 of the display images and the relative
luminance error per region (``object``, ``shadow``, ``edges``, ``rest``), the same against the
additive reference, the reference's noise floor; ``Pa``, ``Pd`` against the state's true lighting;
the probes' irradiance at the object's vertices against Mitsuba's
(:func:`ibl_dr.evaluate.metrics.secondary_irradiance_truth`); each planner effect on and off
(the ablation); the real-time ms per frame at a sun that has not moved, and at the state's first
frame (``realtime_ms_sun_moved``, which rebuilds the per-sun maps).

Writes ``evaluate.json`` (per-frame entries and a ``summary``) and per frame ``augmented.png``,
``reference.png``, ``delta_e.png`` and ``reference.exr`` into the output folder's subfolder
``folder`` (the label as an ASCII name, :func:`ibl_dr.core.io.portable_name`). Regions, forms and
figures: docs/EVALUATE.md.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from ibl_dr.augment.augmenter import Augmenter, AugmentOptions
from ibl_dr.core.display import to_display
from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import json_safe, portable_name, write_json_atomic
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import cache_dir, default_offline_dir, default_output_dir
from ibl_dr.evaluate.frames import cached_frame, true_lighting
from ibl_dr.evaluate.metrics import (
    delta_e2000,
    regions_of,
    secondary_irradiance_truth,
    vertex_sample,
)
from ibl_dr.evaluate.references import FRAME_SPP, Reference, reference_task
from ibl_dr.evaluate.score import score_frame, write_score_images
from ibl_dr.evaluate.states import states_of
from ibl_dr.scene.spec import load_scene
from ibl_dr.sequence.folder import run_tasks


def evaluate_frame(aug, scene, label, when, state, out: Path, *, quick: bool, cache: Path,
                   reference=None):  # fmt: skip
    """One frame's entry (module docstring); writes its images under
    ``out/<portable_name(label)>``.
    ``reference``: the frame's :func:`reference_task` result, if made elsewhere."""

    B = cached_frame(scene, label, state, spp=FRAME_SPP, cache=cache)
    t0 = time.perf_counter()
    warm = aug.frame(B, when)  # warm: the per-sun bases (timed apart)
    ms_sun_moved = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    a = aug.frame(B, when)
    ms_frame = 1e3 * (time.perf_counter() - t0)
    if reference is None:
        reference = reference_task(state, scene_path=str(scene.file), quick=quick)
    ref = Reference.from_pair(*reference, B)
    score = score_frame(a.hdr, ref, regions_of(ref, a.layer, ref.R, B))
    ablation = _ablation(aug, a, B, ref.R, score.ref8, score.exposure, score.regions)
    probes = _probe_error(aug, scene, state, quick)
    d = out / portable_name(label)
    write_score_images(d, score)
    write_exr(d / "reference.exr", ref.R.astype(np.float32))
    return {
        "label": label,
        "folder": d.name,
        "time": str(when),
        "sky": state.kind,
        "sun_scale": state.sun_scale,
        "sky_scale": state.sky_scale,
        **_lighting_entry(a.result.estimate, state),
        "regions": score.metrics,
        **probes,
        "reference_spp": ref.spp,
        "additive_reference": score.additive,
        "reference_noise_delta_e2000_object": score.noise_floor["object"],
        "reference_noise_delta_e2000_shadow": score.noise_floor["shadow"],
        "reference_rel_se": ref.rel_se,
        "plan": None if a.plan is None else a.plan.to_json(),
        "ablation": ablation,
        "realtime_ms": ms_frame,
        "realtime_ms_sun_moved": ms_sun_moved,
        "realtime_ms_stages_sun_moved": warm.ms,
        "realtime_ms_stages": a.ms,
    }


def _lighting_entry(e, state) -> dict:
    """The estimate ``e``'s ``Pa``, ``Pd`` against the state's true lighting (worst channel;
    ``Pd`` only with the sun out) and ``sun_visible``."""
    truth = true_lighting(state)
    Pa_err = e.Pa / truth["Pa"] - 1
    Pd_err = e.Pd / truth["Pd"] - 1 if state.sun_scale > 0 else None
    return {
        "Pa": e.Pa,
        "Pd": e.Pd,
        "Pa_true": truth["Pa"],
        "Pd_true": truth["Pd"],
        "Pa_rel_error": float(np.abs(Pa_err).max()),
        "Pd_rel_error": None if Pd_err is None else float(np.abs(Pd_err).max()),
        "sun_visible": e.sun_visible,
    }


def _probe_error(aug, scene, state, quick: bool) -> dict:
    """The probes' irradiance at the objects' vertices against Mitsuba's
    (:func:`~ibl_dr.evaluate.metrics.secondary_irradiance_truth`): mean relative error over the
    lit vertices, and their count."""
    p, n = vertex_sample(scene, 64 if quick else 256)
    E_true, _ = secondary_irradiance_truth(scene, state, p, n, spp=512 if quick else 4096)
    E_probe = aug.volume.irradiance(p, n)
    lit = np.all(E_true > 0, axis=1)  # vertices on the base face into the ground: no light
    return {
        "probe_irradiance_rel_error": float(
            np.mean(np.abs(E_probe[lit] - E_true[lit]) / E_true[lit])
        ),
        "probe_vertices": int(lit.sum()),
    }


#: The planner's switchable effects (fields of :class:`ibl_dr.render.frame.Lighting`).
EFFECTS = ("sun", "real_shadows", "virtual_shadows")


def _ablation(aug, a, B, R, ref8, exposure, regions) -> dict:
    """For each effect: mean ΔE2000 against the reference with it on and with it off (the
    rest as planned), over the object and shadow regions and wherever the two renders differ;
    ``added`` = off − on, and whether the planner kept it."""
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
    """Evaluate ``scene_path``'s states (:data:`~ibl_dr.evaluate.states.STATES`; ``quick``: two
    states, fewer samples) into ``out``; returns the report (also ``out/evaluate.json``).
    ``workers`` / ``scheduler``: path-trace the references as Dask tasks first
    (:func:`reference_task`), on a local cluster of that many processes or on the cluster at
    that address; the results equal a serial run's. ``supersample``, ``sun_samples``: the
    renderer's (:class:`~ibl_dr.augment.augmenter.AugmentOptions`; 2 and 8 make the study's most
    accurate real-time row, ``ss2-soft8``)."""
    from tqdm import tqdm

    scene = load_scene(scene_path)
    for section in ("camera", "probes"):
        scene.require(section, "ibl-dr evaluate")
    states = states_of(scene, quick=quick)
    offline = Path(offline) if offline else default_offline_dir(scene.name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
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
    options = AugmentOptions(supersample=supersample, sun_samples=sun_samples)
    with Augmenter(scene, offline, options) as aug:
        for (label, when, state), ref in tqdm(
            list(zip(todo, refs, strict=True)), disable=not progress, desc="evaluate"
        ):
            entries.append(
                evaluate_frame(
                    aug, scene, label, when, state, out, quick=quick, cache=cache, reference=ref
                )
            )
    report = {
        "scene": scene.name,
        "machine": one_line(),
        "quick": quick,
        "options": {"supersample": options.supersample, "sun_samples": options.sun_samples},
        "seconds": time.perf_counter() - t_start,
        "frames": entries,
        "summary": summarise(entries),
    }
    report = json_safe(report)
    write_json_atomic(out / "evaluate.json", report)
    return report


def summarise(entries: list[dict]) -> dict:
    """The report's ``summary``: each figure's mean over the frames (``None`` skipped), and the
    ablation's per effect, kept and dropped apart."""
    regions = {
        f"{r}_delta_e2000_mean": _mean(entries, ("regions", r, "delta_e2000_mean"))
        for r in ("object", "shadow", "edges", "rest")
    }
    additive = {
        f"{r}_delta_e2000_mean_additive_reference": _mean(entries, ("additive_reference", r))
        for r in ("object", "shadow")
    }
    flat = ("reference_noise_delta_e2000_object", "reference_noise_delta_e2000_shadow",
            "Pa_rel_error", "Pd_rel_error", "probe_irradiance_rel_error")  # fmt: skip
    return {
        **regions,
        **additive,
        **{k: _mean(entries, (k,)) for k in flat},
        "realtime_ms_per_frame": _mean(entries, ("realtime_ms",)),
        "realtime_ms_per_frame_sun_moved": _mean(entries, ("realtime_ms_sun_moved",)),
        "realtime_ms_sun_maps": _mean(entries, ("realtime_ms_stages_sun_moved", "sun_maps")),
        "ablation": _ablation_summary(entries),
    }


def _ablation_summary(entries: list[dict]) -> dict:
    abl = {}
    for eff in EFFECTS:
        for kept in (True, False):
            v = [f["ablation"][eff]["added"] for f in entries if f["ablation"][eff]["kept"] == kept]
            abl[f"{eff}_{'kept' if kept else 'dropped'}"] = {
                "frames": len(v),
                "added_delta_e2000_mean": float(np.mean(v)) if v else None,
            }
    return abl


def command(args) -> int:
    """``ibl-dr evaluate``: run the evaluation; print the report (``--json``) or its summary."""
    out = Path(args.out) if args.out else default_output_dir("evaluate", Path(args.scene).name)
    rep = run_evaluate(
        args.scene, out, offline=args.offline, quick=args.quick, progress=not args.json,
        workers=args.workers, scheduler=args.scheduler, supersample=args.supersample,
        sun_samples=args.sun_samples,
    )  # fmt: skip
    if args.json:
        print(json.dumps(rep, indent=1, allow_nan=False))
        return 0
    s = rep["summary"]
    print(f"scene {rep['scene']}: {len(rep['frames'])} frames, {rep['seconds']:.0f} s → {out}")
    for f in rep["frames"]:
        r = f["regions"]
        print(
            f"  {f['label']:10s} ΔE2000 object {r['object']['delta_e2000_mean']:.2f}, shadow "
            f"{r['shadow']['delta_e2000_mean'] or 0:.2f}; Pa {100 * f['Pa_rel_error']:.1f} %, "
            f"probes {100 * f['probe_irradiance_rel_error']:.1f} %, {f['realtime_ms']:.1f} ms"
        )
    print(
        f"summary: ΔE2000 object {s['object_delta_e2000_mean']:.2f}, shadow "
        f"{s['shadow_delta_e2000_mean']:.2f}; real time {s['realtime_ms_per_frame']:.1f} ms "
        f"({s['realtime_ms_per_frame_sun_moved']:.0f} ms at a new sun, "
        f"{s['realtime_ms_sun_maps']:.0f} of them the per-sun maps)"
    )
    return 0
