"""``ibl-dr study``: what each step of accuracy costs in time.

For a matrix of configurations of the real-time pipeline (:func:`configurations`, each a change
of :class:`ibl_dr.augment.augmenter.AugmentOptions` from the default) and of the path tracer, on
the lighting states of ``ibl-dr evaluate`` (:data:`ibl_dr.evaluate.states.STATES`): the augmented
frame's ΔE2000 against the converged reference composite (differential rendering, Debevec 1998,
:mod:`ibl_dr.evaluate.differential`) in the object and shadow regions
(:func:`ibl_dr.evaluate.score.score_frame`), and the time per frame in ms (the real-time median
after a warm-up, the per-sun rebuild apart as ``ms_sun_moved``; for the path tracer its two crop
renders).

Writes ``study.csv`` (one :class:`StudyRow` per scene, frame and configuration), ``study.md``
(the table per configuration with the Pareto front and what each step on it costs),
``pareto.png`` (error vs ms) and ``study.json`` into the output folder. References are kept in
``$IBL_DR_CACHE/references`` (:func:`ibl_dr.core.paths.cache_dir`). The matrix and how each
figure is measured: docs/EVALUATE.md.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.core.display import auto_exposure
from ibl_dr.core.io import json_safe, write_figure, write_json_atomic, write_text_atomic
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import cache_dir, default_offline_dir, default_output_dir
from ibl_dr.evaluate import differential as DF
from ibl_dr.evaluate.frames import cached_frame, true_lighting
from ibl_dr.evaluate.metrics import regions_of
from ibl_dr.evaluate.references import FRAME_SPP, cached_reference, dr_sync, reference_noise
from ibl_dr.evaluate.score import FOCUS, FrameScore, score_frame
from ibl_dr.evaluate.states import states_of
from ibl_dr.scene.spec import load_scene


@dataclass(frozen=True)
class Config:
    """One configuration: ``name`` (short id), ``label`` (for the table), ``group`` (what it
    varies), ``options`` the :class:`~ibl_dr.augment.augmenter.AugmentOptions` fields changed
    from the default (:meth:`~ibl_dr.augment.augmenter.Augmenter.variant`'s keywords), or ``spp``
    for a path-traced configuration."""

    name: str
    label: str
    group: str
    options: dict = field(default_factory=dict)
    spp: int | None = None

    @property
    def realtime(self) -> bool:
        return self.spp is None


def configurations(scene, *, quick: bool = False) -> list[Config]:
    """The study's matrix for ``scene`` (module docstring); ``quick``: a subset."""
    h = float(np.min(np.asarray(scene.probes.spacing_m, dtype=np.float64)))

    def spacing(f):
        return Config(
            f"volume-{h * f:g}m", f"volume, spacing {h * f:g} m", "spacing",
            {"probe_spacing": (h * f,) * 3},
        )  # fmt: skip

    full = [
        Config("basic", "Phong + constant ambient (paper's basic)", "ambient",
               {"ambient": "constant", "self_occlusion": False}),
        Config("distant", "distant IBL (one probe at the capture point)", "ambient",
               {"ambient": "distant"}),
        Config("default", f"volume, spacing {h:g} m, M 512, per vertex, light exchange by "
               "radiance (default)", "default"),
        Config("no-self-occlusion", "without the objects' own occlusion and light (the paper's)",
               "ambient", {"self_occlusion": False}),
        Config("self-fit", "the objects' own occlusion by the visibility fit (Jimenez 2016)",
               "ambient", {"self_occlusion": "fit"}),
        spacing(0.5),
        spacing(2.0),
        spacing(4.0),
        Config("M128", "volume, M 128 directions", "directions", {"M": 128}),
        Config("M2048", "volume, M 2048 directions", "directions", {"M": 2048}),
        Config("pixel", "per-pixel lookup", "lookup", {"lookup": "pixel"}),
        Config("2term", "2-term estimate (paper's model)", "estimate", {"model": "2term"}),
        Config("paper-darkening", "paper's shadow darkening", "darkening",
               {"darkening": "paper"}),
        Config("no-occlusion", "no sky occlusion by the objects", "darkening",
               {"occlusion": False}),
        Config("uniform-occlusion", "the objects' sky occlusion as a hidden share (no radiance, "
               "no light back)", "darkening", {"occlusion": "uniform"}),
        Config("env-half", "env map at 1/2 resolution", "env", {"env_scale": 2}),
        Config("env-quarter", "env map at 1/4 resolution", "env", {"env_scale": 4}),
        Config("ss2", "supersampled 2×2 (antialiased edges)", "antialiasing", {"supersample": 2}),
        Config("ss3", "supersampled 3×3", "antialiasing", {"supersample": 3}),
        Config("soft8", "soft shadows, 8 sun samples", "antialiasing", {"sun_samples": 8}),
        Config("ss2-soft8", "supersampled 2×2, 8 sun samples", "antialiasing",
               {"supersample": 2, "sun_samples": 8}),
        Config("ss3-soft8", "supersampled 3×3, 8 sun samples", "antialiasing",
               {"supersample": 3, "sun_samples": 8}),
        Config("ss4", "supersampled 4×4", "antialiasing", {"supersample": 4}),
        Config("ss4-soft8", "supersampled 4×4, 8 sun samples", "antialiasing",
               {"supersample": 4, "sun_samples": 8}),
        Config("pt32", "path traced, 32 spp (16 sun + 16 sky)", "reference", spp=32),
        Config("pt128", "path traced, 128 spp (64 + 64)", "reference", spp=128),
        Config("pt512", "path traced, 512 spp (256 + 256)", "reference", spp=512),
    ]  # fmt: skip
    if quick:
        keep = {"basic", "distant", "default", "no-self-occlusion", f"volume-{2 * h:g}m",
                "M128", "pixel", "2term", "paper-darkening", "env-half", "ss2",
                "pt32"}  # fmt: skip
        full = [c for c in full if c.name in keep]
    return full


# --------------------------------------------------------------------------- the study


@dataclass(frozen=True)
class StudyRow:
    """One measurement: configuration ``config`` (its ``label``, ``group``) on frame ``frame``
    of ``scene``. Per region (``object``, ``shadow``): the mean ΔE2000 and the relative RMSE
    against the reference, and the mean ΔE2000 against its additive form (``*_additive``);
    ``Pa_rel_error`` (real time only); ``ms`` per frame (real time: the median, ``ms_p25``,
    ``ms_p75`` its quartiles, and ``ms_sun_moved`` the first frame at the state's sun); the
    reference's ``reference_spp`` and noise floor (``reference_noise_*``, ΔE2000)."""

    scene: str
    frame: str
    config: str
    label: str
    group: str
    ms_sun_moved: float | None = None
    Pa_rel_error: float | None = None
    object_delta_e2000: float | None = None
    object_rmse_rel: float | None = None
    object_delta_e2000_additive: float | None = None
    shadow_delta_e2000: float | None = None
    shadow_rmse_rel: float | None = None
    shadow_delta_e2000_additive: float | None = None
    reference_noise_object: float | None = None
    reference_noise_shadow: float | None = None
    ms: float | None = None
    reference_spp: int | None = None
    ms_p25: float | None = None
    ms_p75: float | None = None

    def to_dict(self) -> dict:
        """The row for ``study.json`` / ``study.csv`` (a path-traced row has no quartiles)."""
        d = dataclasses.asdict(self)
        if self.ms_p25 is None and self.ms_p75 is None:
            del d["ms_p25"], d["ms_p75"]
        return d


def _error_fields(score: FrameScore) -> dict:
    """The :class:`StudyRow` error fields of a frame's score."""
    out = {}
    for name in FOCUS:
        m = score.metrics[name]
        out[f"{name}_delta_e2000"] = m["delta_e2000_mean"]
        out[f"{name}_rmse_rel"] = m["rmse_rel"]
        out[f"{name}_delta_e2000_additive"] = score.additive[name]
    return out


def _time_round_robin(configs, variants, B, when, reps: int) -> dict:
    """``{config: {"ms", "ms_p25", "ms_p75"}}``: the median and quartiles of ``reps`` frames of
    each variant, the variants taking turns (so a slow spell of the machine falls on all of them
    alike)."""
    ts = {c: [] for c in configs}
    for _ in range(reps):
        for c in configs:
            aug = variants[c]
            t = time.perf_counter()
            aug.frame(B, when)
            ts[c].append(1e3 * (time.perf_counter() - t))
    out = {}
    for c in configs:
        p25, p75 = (float(x) for x in np.percentile(ts[c], [25, 75]))
        out[c] = {"ms": float(np.median(ts[c])), "ms_p25": p25, "ms_p75": p75}
    return out


def _checked_scene(scene_path):
    """The scene at ``scene_path``, which must have lighting states
    (:data:`ibl_dr.evaluate.states.STATES`)."""

    scene = load_scene(scene_path)
    states_of(scene, who=f"study: {scene.file}")
    return scene


def study_scene(scene_path, *, offline=None, quick=False, reps=None,
                progress=True) -> list[StudyRow]:  # fmt: skip
    """The study's rows for one scene (module docstring)."""
    from tqdm import tqdm

    scene = _checked_scene(scene_path)
    offline = Path(offline) if offline else default_offline_dir(scene.name)
    states = states_of(scene, quick=quick)
    reps = reps or (5 if quick else 15)
    cfgs = configurations(scene, quick=quick)
    rows = []
    with Augmenter(scene, offline) as base:
        variants = {}
        try:
            bar = tqdm(total=len(states) * len(cfgs), disable=not progress, desc=scene.name)
            for ls in states:
                rows += _state_rows(scene, ls, base, variants, cfgs, quick=quick, reps=reps,
                                    bar=bar)  # fmt: skip
            bar.close()
        finally:
            for v in variants.values():
                if v is not base:
                    v.close()
    return rows


def _state_rows(scene, ls, base, variants, cfgs, *, quick, reps, bar) -> list[StudyRow]:
    """The rows of every configuration on the lighting state ``ls``; ``variants``: the real-time
    configurations' augmenters by name (made here when missing, ``base`` the default's)."""
    root = cache_dir()
    when, state = ls.state(scene)
    B = cached_frame(scene, ls.label, state, spp=FRAME_SPP, cache=root / "frames")
    a0 = base.frame(B, when)
    truth = true_lighting(state)
    ref = cached_reference(
        scene, state, B, spp=128 if quick else 512, max_passes=2 if quick else 8,
        cache=root / "references",
    )  # fmt: skip
    regions = regions_of(ref, a0.layer, ref.R, B)
    regions = {name: regions[name] for name in FOCUS}
    exposure = auto_exposure(ref.R)
    noise = reference_noise(ref.R_half, regions, exposure)
    common = dict(scene=scene.name, frame=ls.label, reference_spp=ref.spp,
                  **{f"reference_noise_{k}": v for k, v in noise.items()})  # fmt: skip
    rows = []
    for cfg in cfgs:
        if cfg.realtime:
            test, fields = _realtime_frame(cfg, base, variants, B, when, truth)
        else:
            test, fields = _path_traced_frame(cfg, scene, state, ref, B)
        score = score_frame(test, ref, regions, exposure=exposure, noise=False)
        rows.append(StudyRow(config=cfg.name, label=cfg.label, group=cfg.group, **common,
                             **fields, **_error_fields(score)))  # fmt: skip
        bar.update()
    timed = _time_round_robin([r.config for r in rows if r.ms is None], variants, B, when, reps)
    return [dataclasses.replace(r, **timed[r.config]) if r.config in timed else r for r in rows]


def _realtime_frame(cfg, base, variants, B, when, truth) -> tuple[np.ndarray, dict]:
    """The augmented frame of a real-time configuration (after the frame that builds its
    per-sun maps, timed as ``ms_sun_moved``) and its row fields; ``ms`` is timed later."""
    if cfg.name not in variants:
        variants[cfg.name] = base.variant(**cfg.options) if cfg.options else base
    aug = variants[cfg.name]
    t = time.perf_counter()
    aug.frame(B, when)  # the per-sun maps of this variant (timed apart)
    ms_sun_moved = 1e3 * (time.perf_counter() - t)
    aug.estimator.reset_draws()  # every configuration: the same samples
    a = aug.frame(B, when)
    Pa_err = float(np.abs(a.result.estimate.Pa / truth["Pa"] - 1).max())
    return a.hdr, {"ms_sun_moved": ms_sun_moved, "Pa_rel_error": Pa_err, "ms": None}


def _path_traced_frame(cfg, scene, state, ref, B) -> tuple[np.ndarray, dict]:
    """The path tracer's composite at ``cfg.spp`` (one pass, seed ``1000 + spp``) and its
    row fields (``ms``: the wall time of its two crop renders)."""
    # not billed to the path tracer: the variants' pending Dr.Jit work and garbage (their ray
    # casts, freed arrays)
    dr_sync()
    gc.collect()
    t = time.perf_counter()
    pair = DF.render_pair(
        scene, state, ref.virtual, ref.shadow_on_real, spp=cfg.spp, max_passes=1,
        seed=1000 + cfg.spp,  # not the list position
    )  # fmt: skip
    ms = 1e3 * (time.perf_counter() - t)
    return DF.composite(pair, B), {"ms": ms}


# --------------------------------------------------------------------------- summary


def summarise(rows: list[StudyRow]) -> list[dict]:
    """One entry per configuration (in the rows' order): the mean over frames of the object and
    shadow ΔE2000, their mean (``delta_e2000``, the study's error), the mean ms per frame, per
    scene figures, and ``pareto`` — on the front of error against time."""
    names = list(dict.fromkeys(r.config for r in rows))
    out = []
    for n in names:
        rs = [r for r in rows if r.config == n]

        def mean(key, rs=rs):
            v = [getattr(r, key) for r in rs if getattr(r, key) is not None]
            return float(np.mean(v)) if v else None

        e = {"config": n, "label": rs[0].label, "group": rs[0].group,
             "frames": len(rs), "object_delta_e2000": mean("object_delta_e2000"),
             "shadow_delta_e2000": mean("shadow_delta_e2000"), "ms": mean("ms"),
             "ms_sun_moved": mean("ms_sun_moved"),
             "object_delta_e2000_additive": mean("object_delta_e2000_additive"),
             "shadow_delta_e2000_additive": mean("shadow_delta_e2000_additive"),
             "reference_noise_object": mean("reference_noise_object"),
             "reference_noise_shadow": mean("reference_noise_shadow")}  # fmt: skip
        parts = [x for x in (e["object_delta_e2000"], e["shadow_delta_e2000"]) if x is not None]
        e["delta_e2000"] = float(np.mean(parts)) if parts else None
        e["scenes"] = {}
        for sc in dict.fromkeys(r.scene for r in rs):
            rs_s = [r for r in rs if r.scene == sc]
            e["scenes"][sc] = {
                k: mean(k, rs_s) for k in ("object_delta_e2000", "shadow_delta_e2000")
            }
        out.append(e)
    front = pareto_front([(e["ms"], e["delta_e2000"]) for e in out], rel_tol=TIME_TOLERANCE)
    for i, e in enumerate(out):
        e["pareto"] = i in front
    return out


#: Timings here scatter by about this much between runs: a configuration less than this
#: fraction faster than another counts as no faster (the front is not drawn through noise).
TIME_TOLERANCE = 0.10


def pareto_front(points, *, rel_tol: float = 0.0) -> list[int]:
    """Indices of the points ``(cost, error)`` that no other point beats — lower error at a
    cost at most ``(1 + rel_tol)`` times theirs — ordered by cost. (With ``rel_tol > 0`` this
    is not transitive: a point can be beaten only by one that is itself beaten.)"""
    front = []
    for i, (c, e) in enumerate(points):
        beaten = any(
            (e2 < e and c2 <= c * (1 + rel_tol)) or (e2 == e and c2 < c)
            for j, (c2, e2) in enumerate(points)
            if j != i
        )
        if not beaten:
            front.append(i)
    return sorted(front, key=lambda i: (points[i][0], points[i][1]))


def _fmt(x, f="{:.2f}"):
    return "—" if x is None else f.format(x)


def markdown(summary: list[dict], meta: dict) -> str:
    """The study's Markdown: the table per configuration and the steps along the front."""
    floor = {k: summary[0].get(f"reference_noise_{k}") if summary else None
             for k in ("object", "shadow")}  # fmt: skip
    lines = [
        "# Accuracy–time study",
        "",
        f"Command: `{meta['command']}` ({meta['seconds'] / 60:.1f} min). Machine: "
        f"{meta['machine']}. Scenes: {', '.join(meta['scenes'])}; frames: "
        f"{meta['frames']} (the states of `ibl-dr evaluate`); references: differential "
        f"rendering (ratio form, sun and sky rendered apart) to ≤ 0.5 % relative standard error "
        f"or {meta['reference_max_spp']} spp; their own noise floor (ΔE2000 of one half of "
        f"the samples against the other, / √2): object {_fmt(floor['object'])}, shadow "
        f"{_fmt(floor['shadow'])}.",
        "",
        "Error: mean ΔE2000 of the display images against the reference, over the virtual "
        "object's pixels and over its shadow on the real scene (off the silhouettes); "
        "`mean` is the two averaged. Time: the real-time pipeline's median ms per frame "
        "(estimate + probes + render + composite) at a sun that has not moved or, for the path "
        "tracer, its crop renders; *sun moved*: the first frame at each state's sun (one frame "
        "per state: noisier), with what the configuration rebuilds itself — its shadow "
        "volumes, sun-sample shares and light-exchange terms, and its own per-sun maps where "
        "it changes them; the default's frame comes first and builds the shared maps. "
        "**P**: on the Pareto front — no configuration is more accurate at a time less than "
        f"{100 * TIME_TOLERANCE:.0f} % above its own (timings here scatter by about that much).",
        "",
        "| configuration | varies | object ΔE | shadow ΔE | mean ΔE | ms / frame | sun moved | P |",
        "|---|---|---:|---:|---:|---:|---:|:-:|",
    ]
    for e in summary:
        lines.append(
            f"| {e['label']} | {e['group']} | {_fmt(e['object_delta_e2000'])} | "
            f"{_fmt(e['shadow_delta_e2000'])} | {_fmt(e['delta_e2000'])} | "
            f"{_fmt(e['ms'], '{:.1f}')} | {_fmt(e.get('ms_sun_moved'), '{:.0f}')} | "
            f"{'**P**' if e['pareto'] else ''} |"
        )
    front = sorted((e for e in summary if e["pareto"]), key=lambda e: e["ms"])
    lines += ["", "## Along the front: what each step of accuracy costs", "",
              "| step | mean ΔE | ms / frame | ΔE gained | ms added |",
              "|---|---:|---:|---:|---:|"]  # fmt: skip
    prev = None
    for e in front:
        gain = "" if prev is None else f"{prev['delta_e2000'] - e['delta_e2000']:.2f}"
        cost = "" if prev is None else f"{e['ms'] - prev['ms']:.1f}"
        lines.append(f"| {e['label']} | {e['delta_e2000']:.2f} | {e['ms']:.1f} | {gain} | {cost} |")
        prev = e
    scenes = meta["scenes"]
    lines += ["", "## Per scene (object / shadow ΔE)", "",
              "| configuration | " + " | ".join(scenes) + " |",
              "|---|" + "---:|" * len(scenes)]  # fmt: skip
    for e in summary:
        cells = []
        for s in scenes:
            v = e["scenes"].get(s, {})
            cells.append(
                f"{_fmt(v.get('object_delta_e2000'))} / {_fmt(v.get('shadow_delta_e2000'))}"
            )
        lines.append(f"| {e['label']} | " + " | ".join(cells) + " |")
    lines += ["", "## Against the additive form of the reference (Debevec 1998)", "",
              "The same renders against `B + L_obj − L_noobj`, which keeps the frame's own "
              "noise whole under the objects' shadows (`ibl_dr/evaluate/differential.py`).", "",
              "| configuration | object ΔE | shadow ΔE |", "|---|---:|---:|"]  # fmt: skip
    for e in summary:
        lines.append(f"| {e['label']} | {_fmt(e.get('object_delta_e2000_additive'))} | "
                     f"{_fmt(e.get('shadow_delta_e2000_additive'))} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def pareto_plot(path, summary: list[dict], meta: dict) -> None:
    """Mean ΔE2000 against ms per frame (log), the front joined, each point named."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    groups = []  # points that sit on each other share one label
    for e in sorted(summary, key=lambda e: e["delta_e2000"]):
        c = "tab:blue" if e["group"] != "reference" else "tab:orange"
        ax.scatter(e["ms"], e["delta_e2000"], color=c, zorder=3,
                   edgecolors="k" if e["pareto"] else "none")  # fmt: skip
        for g in groups:
            if abs(g[0]["delta_e2000"] - e["delta_e2000"]) < 0.1 and (
                max(g[0]["ms"], e["ms"]) / min(g[0]["ms"], e["ms"]) < 1.2
            ):
                g.append(e)
                break
        else:
            groups.append([e])
    for g in groups:
        names = [e["config"] for e in g]
        text = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
        ax.annotate(text, (g[0]["ms"], g[0]["delta_e2000"]), textcoords="offset points",
                    xytext=(4, -10 if len(g) > 1 else 3), fontsize=7)  # fmt: skip
    front = sorted((e for e in summary if e["pareto"]), key=lambda e: e["ms"])
    ax.step([e["ms"] for e in front], [e["delta_e2000"] for e in front], where="post",
            color="k", lw=0.8, label="Pareto front")  # fmt: skip
    ax.scatter([], [], color="tab:blue", label="real time")
    ax.scatter([], [], color="tab:orange", label="path traced (Mitsuba)")
    ax.set_xscale("log")
    ax.set_xlabel("ms per frame")
    ax.set_ylabel("mean ΔE2000 (object and shadow regions)")
    ax.set_title(f"Accuracy vs time — {', '.join(meta['scenes'])}\n{meta['machine']}",
                 fontsize=8)  # fmt: skip
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_figure(path, fig)


def write_csv(path, rows: list[StudyRow]) -> None:
    """``study.csv``: one line per row, empty cells for ``None``."""
    import csv
    import io

    cols = ["scene", "frame", "config", "group", "label", "object_delta_e2000",
            "shadow_delta_e2000", "object_rmse_rel", "shadow_rmse_rel",
            "object_delta_e2000_additive", "shadow_delta_e2000_additive", "Pa_rel_error", "ms",
            "ms_p25", "ms_p75", "ms_sun_moved", "reference_spp", "reference_noise_object",
            "reference_noise_shadow"]  # fmt: skip
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        d = r.to_dict()
        w.writerow({k: ("" if d.get(k) is None else d[k]) for k in cols})
    write_text_atomic(path, buf.getvalue())


def run_study(scenes, out, *, quick=False, offline_root=None, progress=True) -> dict:
    """The study on ``scenes`` (paths) into ``out`` (module docstring); returns the report."""
    import sys

    t0 = time.perf_counter()
    for s in scenes:  # every scene checked before any work or output
        _checked_scene(s)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for s in scenes:
        off = Path(offline_root) / Path(s).name if offline_root else None
        rows += study_scene(s, offline=off, quick=quick, progress=progress)
    summary = summarise(rows)
    meta = {
        "command": "ibl-dr " + " ".join(sys.argv[1:])
        if sys.argv[0].endswith("ibl-dr")
        else "ibl-dr study" + (" --quick" if quick else ""),
        "machine": one_line(),
        "scenes": list(dict.fromkeys(r.scene for r in rows)),
        "frames": len({(r.scene, r.frame) for r in rows}),
        "reference_max_spp": max(r.reference_spp for r in rows),
        "quick": quick,
        "seconds": time.perf_counter() - t0,
    }
    report = json_safe({**meta, "summary": summary, "rows": [r.to_dict() for r in rows]})
    write_csv(out / "study.csv", rows)
    write_text_atomic(out / "study.md", markdown(summary, meta))
    pareto_plot(out / "pareto.png", summary, meta)
    write_json_atomic(out / "study.json", report)
    return report


#: The embedded scenes the study runs on by default.
DEFAULT_STUDY_SCENES = ["scenes/courtyard", "scenes/parking"]


def command(args) -> int:
    """``ibl-dr study``: run the study; print its summary (a line per configuration, or JSON)."""
    scenes = args.scene or (["scenes/courtyard"] if args.quick else DEFAULT_STUDY_SCENES)
    out = Path(args.out) if args.out else default_output_dir("study", "quick" if args.quick else "")
    rep = run_study(
        scenes, out, quick=args.quick, offline_root=args.offline_root, progress=not args.json
    )
    if args.json:
        print(json.dumps(rep["summary"], indent=1, allow_nan=False))
        return 0
    print(f"{len(rep['rows'])} measurements, {rep['seconds'] / 60:.1f} min → {out}")
    for e in rep["summary"]:
        front = "  (Pareto)" if e["pareto"] else ""
        print(
            f"  {e['config']:16s} ΔE2000 object {e['object_delta_e2000']:.2f}, shadow "
            f"{e['shadow_delta_e2000'] or 0:.2f}; {e['ms']:8.1f} ms{front}"
        )
    return 0
