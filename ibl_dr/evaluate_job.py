"""``ibl-dr evaluate``: the real-time augmented frame against a path-traced reference composite.

For each lighting state of a scene (several sun positions and a cloud over the sun, the
capture's sky): the camera frame path-traced by Mitsuba ``sunsky`` without the virtual objects,
1 % sensor noise (:func:`ibl_dr.frames.cached_frame`); the augmented frame of
:class:`ibl_dr.augment.Augmenter` (estimate → relight basis → probes → render → composite); the
reference by differential rendering (:mod:`ibl_dr.differential`, its ratio form :data:`FORM`; the
additive form's figures beside it); and their differences:

- ΔE2000 of the display images (one exposure, the reference's), mean and 95th percentile, and
  the relative luminance error and RMSE, per region — ``object`` (virtual-object pixels off its
  silhouette), ``shadow`` (real pixels the reference darkens by ≥ 10 % or where an object blocks
  the sun, off the silhouette: defined by the reference alone, so a renderer that darkens more
  pixels does not dilute it), ``edges`` (the silhouette: the reference's pixel filter blends
  there, the rasteriser does not), ``rest``;
- ``Pa``, ``Pd`` against the true lighting of the state;
- probe irradiance at the object's vertices against Mitsuba's
  (:func:`ibl_dr.evaluate.secondary_irradiance_truth`);
- real-time milliseconds per frame (estimate + probes + render + composite) at a sun that has
  not moved; ``realtime_ms_sun_moved``: the state's first frame, which rebuilds the per-sun
  maps, shadow volumes and sun-sample shares, with its stages (``sun_maps``: the estimate and
  relight bases, most of it).

Writes ``evaluate.json`` (per-frame entries and a ``summary``) and per frame ``augmented.png``,
``reference.png``, ``delta_e.png`` and ``reference.exr`` into the output folder's subfolder
``folder`` (the label as an ASCII name, :func:`ibl_dr.io.portable_name`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class LightingState:
    """One evaluation frame's lighting: ``label``, local ``clock`` time (HH:MM) on ``day``
    (ISO date; default the scene's capture day), ``sun_scale``, ``sky_scale``, and ``sky``: the
    scene's own sky when ``None``, else a ``[capture.truth]``-like table of another
    (:func:`ibl_dr.skies.sky_state`)."""

    label: str
    clock: str
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    sky: dict | None = None
    day: str | None = None

    def when(self, scene) -> str:
        return f"{self.day or scene.capture.time.date().isoformat()}T{self.clock}:00"

    def state(self, scene):
        """``(when, sky state)`` of this frame at ``scene``."""
        from ibl_dr.skies import sky_state
        from ibl_dr.sun import sun_position

        when = self.when(scene)
        l = sun_position(scene.site, when).direction
        st = sky_state(scene, l, sun_scale=self.sun_scale, sky_scale=self.sky_scale,
                       sky=self.sky)  # fmt: skip
        return when, st


#: Other skies for the states (``match_Pa``: as bright as the scene's own sky at that sun).
CITY_OVERCAST = {"sky": "hdri", "file": "sky/city.exr", "heading_deg": 0.0, "match_Pa": True}
CIE_OVERCAST = {"sky": "cie", "type": 1, "Pa": [1.0, 1.0, 1.0], "match_Pa": True}

#: The lighting states of each embedded scene, on its capture day.
STATES = {
    "courtyard": [
        LightingState("morning", "10:00"),
        LightingState("noon", "13:00"),
        LightingState("afternoon", "17:30"),
        LightingState("cloud", "13:00", 0.2, 1.1),
    ],
    "parking": [
        LightingState("morning", "10:00"),
        LightingState("noon", "13:00"),
        LightingState("afternoon", "15:30"),
        LightingState("cloud", "13:00", 0.2, 1.1),
    ],
    # under the real sky of its capture (park.exr), the sun moved in azimuth at the capture's
    # elevation (a later day: the map turned with it is then still a real sky); the overcast
    # state under city.exr
    "plaza": [
        LightingState("clear", "17:09"),
        LightingState("sun moved 15°", "18:54", day="2026-04-10"),
        LightingState("thin cloud", "17:09", 0.35, 1.1),
        LightingState("overcast", "17:09", 0.0, 0.8, CITY_OVERCAST),
    ],
}
FRAME_SPP = 128
#: The reference's form for the metrics (:func:`ibl_dr.differential.composite`): the ratio form
#: scales the frame's noise with the shading as the compositor does; the additive one (Debevec
#: 1998) is reported beside it (``additive_reference``).
FORM = "ratio"


def _region_mean(x: np.ndarray, m: np.ndarray) -> float | None:
    return float(x[m].mean()) if m.any() else None


def half_composites(pair, B) -> np.ndarray | None:
    """``(2, H, W, 3)``: the reference composites (:data:`FORM`) of the pair's two independent
    halves, its even and odd passes; None for a one-pass pair."""
    from ibl_dr import differential as DF

    if pair.halves is None:
        return None
    return np.stack([DF.composite(pair.half(j), B, form=FORM) for j in (0, 1)])


def reference_noise(halves, regions, exposure) -> dict:
    """``{"object", "shadow"}``: the reference's own noise floor, the mean ΔE2000 between the
    composites of its two halves (:func:`half_composites`) over each region, / √2 (the ΔE of
    one half against the truth, for noise small against the signal); None where the region is
    empty or there are no halves."""
    from ibl_dr.display import to_display
    from ibl_dr.evaluate import delta_e2000

    if halves is None or len(halves) < 2:
        return {"object": None, "shadow": None}
    h0, h1 = (to_display(h, exposure=exposure) for h in halves[:2])
    dh = delta_e2000(h0, h1) / np.sqrt(2)
    return {name: _region_mean(dh, regions[name]) for name in ("object", "shadow")}


def _regions(ref_layer, res, R, B):
    """Boolean ``(H, W)`` masks of the metric regions (module docstring)."""
    from ibl_dr.offline import non_edge_mask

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


def _vertex_sample(scene, n: int, seed: int = 0):
    from ibl_dr.scene import virtual_mesh

    pts, nrm = [], []
    for v in scene.virtual_objects:
        m = virtual_mesh(v)
        pts.append(m.vertices)
        nrm.append(m.normals)
    p, q = np.concatenate(pts), np.concatenate(nrm)
    k = np.random.default_rng(seed).choice(len(p), size=min(n, len(p)), replace=False)
    q = q[k] / np.linalg.norm(q[k], axis=1, keepdims=True)
    return p[k] + 1e-3 * q, q


def reference_task(state, *, scene_path: str, quick: bool, spp=None, passes=None):
    """``(ReferenceLayer, ReferencePair)`` of ``state``: the masks (Mitsuba ray tracing) and the
    converged crop renders with and without the objects (:func:`ibl_dr.differential.
    render_pair`; ``spp`` per pass and at most ``passes`` passes, by default those of
    ``quick``). Needs only the scene, so it runs anywhere (a Dask worker, see
    :func:`ibl_dr.sequence.run_tasks`)."""
    from ibl_dr import differential as DF
    from ibl_dr.frames import true_lighting
    from ibl_dr.render.mitsuba_check import reference_layer
    from ibl_dr.render.realtime import Lighting
    from ibl_dr.scene import load_scene

    scene = load_scene(scene_path)
    truth = true_lighting(state)
    lit = Lighting(Pa=truth["Pa"], Pd=truth["Pd"], l=np.asarray(state.l), coeffs=None,
                   sun=state.sun_scale > 0)  # fmt: skip
    layer = reference_layer(scene, None, lit)  # the masks; the references are path-traced
    pair = DF.render_pair(
        scene, state, layer.virtual, layer.shadow_on_real,
        spp=spp or (128 if quick else 512), max_passes=passes or (2 if quick else 8), seed=3,
    )  # fmt: skip
    return layer, pair


def evaluate_frame(aug, scene, label, when, state, out: Path, *, quick: bool, cache: Path,
                   reference=None):  # fmt: skip
    """One frame's entry (module docstring); writes its images under
    ``out/<portable_name(label)>``.
    ``reference``: the frame's :func:`reference_task` result, if made elsewhere."""
    from ibl_dr import differential as DF
    from ibl_dr.display import auto_exposure, to_display
    from ibl_dr.evaluate import delta_e2000, region_metrics, secondary_irradiance_truth
    from ibl_dr.frames import cached_frame, true_lighting
    from ibl_dr.io import portable_name, write_exr, write_png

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
    regions = _regions(ref_layer, a.layer, R, B)
    metrics = {name: region_metrics(a.hdr, R, dE, m) for name, m in regions.items()}
    R_add = DF.composite(pair, B, form="additive")
    dE_add = delta_e2000(test8, to_display(R_add, exposure=k))
    additive = {name: _region_mean(dE_add, regions[name]) for name in ("object", "shadow")}
    floor = reference_noise(half_composites(pair, B), regions, k)
    ablation = _ablation(aug, a, B, R, ref8, k, regions)
    p, n = _vertex_sample(scene, 64 if quick else 256)
    E_true, _ = secondary_irradiance_truth(scene, state, p, n, spp=512 if quick else 4096)
    E_probe = aug.volume.irradiance(p, n)
    lit_pts = np.all(E_true > 0, axis=1)  # vertices on the base face into the ground: no light
    d = out / portable_name(label)
    d.mkdir(parents=True, exist_ok=True)
    write_png(d / "augmented.png", test8)
    write_png(d / "reference.png", ref8)
    write_png(d / "delta_e.png", _heat(dE, 5.0))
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

    from ibl_dr.display import to_display
    from ibl_dr.evaluate import delta_e2000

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


def _heat(x: np.ndarray, vmax: float) -> np.ndarray:
    """8-bit RGB heat map of ``x`` over ``[0, vmax]`` (matplotlib ``magma``)."""
    from matplotlib import colormaps

    return (colormaps["magma"](np.clip(x / vmax, 0, 1))[..., :3] * 255).astype(np.uint8)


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
    run's. ``supersample``, ``sun_samples``: the renderer's (:class:`~ibl_dr.augment.
    Augmenter`; 2 and 8 make the study's most accurate real-time row, ``ss2-soft8``)."""
    from tqdm import tqdm

    from ibl_dr.augment import Augmenter
    from ibl_dr.io import json_safe, write_json_atomic
    from ibl_dr.machine import one_line
    from ibl_dr.scene import load_scene

    scene = load_scene(scene_path)
    if scene.name not in STATES:
        raise ValueError(
            f"evaluate: no lighting states for scene {scene.name!r}; known: {list(STATES)}"
        )
    offline = Path(offline) if offline else Path("results") / "offline" / scene.name
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    states = STATES[scene.name]
    if quick:
        states = [states[1], states[3]]
    cache = Path(__file__).resolve().parents[1] / ".cache" / "frames"
    t_start = time.perf_counter()
    entries = []
    todo = [(s.label, *s.state(scene)) for s in states]
    refs = [None] * len(todo)
    if workers or scheduler:
        from ibl_dr.sequence import run_tasks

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
