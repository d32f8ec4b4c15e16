#!/usr/bin/env python3
"""Illumination estimate (Pa, Pd) on Mitsuba-path-traced frames of the embedded scenes.

    python scripts/estimate_study.py [--scenes courtyard parking] [--draws 20] [--spp 128]

For each scene: frames at several sun positions and sun/sky scales (a cloud over the sun, an
overcast sky), path-traced by Mitsuba under the state's sky (``sunsky``, CIE, or the plaza's
real one; ``ibl_dr.evaluate.skies``) with 1 % sensor noise (``ibl_dr.evaluate.frames``); the true
``Pa``, ``Pd`` of each state (docs/CONVENTIONS.md). Each frame is estimated ``--draws``
times from 500 random samples by :class:`ibl_dr.perframe.estimator.FrameEstimator`, for the 3-term
model (ours; footprint and per-pixel sampling) and the paper's 2-term model (uniform-dome and
sky-shape ``c``). Needs the full offline maps in ``results/offline/<scene>`` (made by
``ibl-dr offline`` or ``scripts/offline_results.py``; run here when missing). Frames are cached
in ``$IBL_DR_CACHE/frames``.

Writes ``results/estimate.md`` and ``results/estimate_study.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ibl_dr.cli.offline import ensure_offline
from ibl_dr.core.paths import cache_dir
from ibl_dr.evaluate.frames import cached_frame, true_lighting
from ibl_dr.offline.sky import horizontal_sky_irradiance
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import sun_position

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ibl_dr.core.io import json_safe, write_json_atomic, write_text_atomic  # noqa: E402
from ibl_dr.core.machine import one_line  # noqa: E402
from ibl_dr.evaluate.states import CIE_OVERCAST, CITY_OVERCAST  # noqa: E402
from ibl_dr.evaluate.states import LightingState as S  # noqa: E402

#: The frames of each scene, on its capture day: the sunsky scenes under their own analytic sky
#: and a CIE overcast sky (a shape their capture never showed); the plaza under the real sky of
#: its capture (sun as captured, moved, behind cloud) and two overcast skies of other makes.
STATES = {
    "courtyard": [
        S("morning", "09:30"),
        S("noon", "13:00"),
        S("afternoon", "17:00"),
        S("evening", "19:30"),
        S("thin cloud", "13:00", 0.5, 1.0),
        S("cloud", "13:00", 0.2, 1.1),
        S("overcast", "13:00", 0.0, 0.6),
        S("overcast, CIE 1", "13:00", 0.0, 0.6, CIE_OVERCAST),
    ],
    "parking": [
        S("morning", "09:30"),
        S("noon", "13:00"),
        S("afternoon", "15:30"),
        S("thin cloud", "13:00", 0.5, 1.0),
        S("cloud", "13:00", 0.2, 1.1),
        S("overcast", "13:00", 0.0, 0.6),
        S("overcast, CIE 1", "13:00", 0.0, 0.6, CIE_OVERCAST),
    ],
    "plaza": [
        S("clear", "17:09"),
        S("sun moved 7°", "18:29", day="2026-03-29"),
        S("sun moved 15°", "18:54", day="2026-04-10"),
        S("thin cloud", "17:09", 0.35, 1.1),
        S("cloud, moved 15°", "18:54", 0.35, 1.1, day="2026-04-10"),
        S("overcast, city HDR", "17:09", 0.0, 0.8, CITY_OVERCAST),
        S("overcast, CIE 1", "17:09", 0.0, 0.8, CIE_OVERCAST),
    ],
}
CONFIGS = [
    ("3-term, sky shape, footprint", dict(model="3term", sky="shape", sampling="footprint")),
    # how the measured sky is carried to another sun (docs/SKIES.md): only where it can differ,
    # under the real sky (under sunsky the fit is exact and every carry is the model)
    (
        "3-term, captured sky not carried",
        dict(model="3term", sky="shape", sampling="footprint", sky_carry="capture"),
    ),
    (
        "3-term, fitted sky model only",
        dict(model="3term", sky="shape", sampling="footprint", sky_carry="model"),
    ),
    ("3-term, sky shape, per pixel", dict(model="3term", sky="shape", sampling="pixel")),
    ("2-term (paper), uniform dome", dict(model="2term", sky="uniform", sampling="pixel")),
    ("2-term, sky shape, footprint", dict(model="2term", sky="shape", sampling="footprint")),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=list(STATES))
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument(
        "--report-only", action="store_true", help="rewrite estimate.md from the saved JSON"
    )
    a = ap.parse_args(argv)
    if a.report_only:
        import json

        saved = json.loads((ROOT / "results" / "estimate_study.json").read_text())
        a.draws, a.spp = saved["draws"], saved["spp"]
        md = _markdown(saved["rows"], a, saved.get("seconds", 0.0), saved["machine"])
        write_text_atomic(ROOT / "results" / "estimate.md", md)
        return 0

    cache = cache_dir("frames")
    cache.mkdir(parents=True, exist_ok=True)
    rows, t_start = [], time.perf_counter()
    for name in a.scenes:
        scene = load_scene(ROOT / "scenes" / name)
        off = ensure_offline(scene, ROOT / "results" / "offline" / name)
        ests = {lab: FrameEstimator(scene, off, **kw) for lab, kw in CONFIGS
                if "sky_carry" not in kw or scene.capture.truth.get("sky") == "hdri"}  # fmt: skip
        for ls in STATES[name]:
            label, sun_scale = ls.label, ls.sun_scale
            when, state = ls.state(scene)
            sp = sun_position(scene.site, when)
            truth = true_lighting(state)
            I = cached_frame(scene, label, state, spp=a.spp, cache=cache)
            for lab, fe in ests.items():
                t0 = time.perf_counter()
                fe.estimate(I, when)  # warm: the per-sun basis (timed apart)
                t_basis = time.perf_counter() - t0
                errs, vis, ms, inside, rel_sig, chosen = [], [], [], [], [], []
                sun = fe.sun_at(when)
                for _ in range(a.draws):
                    t0 = time.perf_counter()
                    r = fe.estimate(I, sun)
                    e = r.estimate
                    ms.append(1e3 * (time.perf_counter() - t0))
                    pd = np.where(truth["Pd"] > 0, e.Pd / np.maximum(truth["Pd"], 1e-300) - 1, e.Pd)
                    errs.append(np.concatenate([e.Pa / truth["Pa"] - 1, pd]))
                    vis.append(e.sun_visible)
                    err = np.abs(np.concatenate([e.Pa - truth["Pa"], e.Pd - truth["Pd"]]))
                    sig = np.concatenate([e.Pa_sigma, e.Pd_sigma])
                    inside.append(err <= 2 * sig)
                    ref = np.concatenate([truth["Pa"], truth["Pd"]])
                    rel_sig.append(np.where(ref > 0, sig / np.where(ref > 0, ref, 1.0), np.nan))
                    chosen.append(r.sky_source.get("selected", r.sky_source.get("source")))
                E = np.array(errs)
                med = np.median(E, axis=0)
                seen = _completed_sky_error(fe, ls, sp, truth)
                rows.append(
                    dict(
                        scene=name,
                        state=label,
                        time=when,
                        sun_elevation_deg=sp.elevation_deg,
                        sky=state.kind,
                        sun_scale=sun_scale,
                        sky_scale=ls.sky_scale,
                        config=lab,
                        Pa_true=truth["Pa"].tolist(),
                        Pd_true=truth["Pd"].tolist(),
                        Pa_rel_error_median=med[:3].tolist(),
                        Pd_rel_error_median=med[3:].tolist(),
                        Pa_abs_rel_error_max_channel=float(np.abs(med[:3]).max()),
                        Pd_abs_rel_error_max_channel=float(np.abs(med[3:]).max())
                        if sun_scale > 0
                        else None,
                        Pd_overcast=med[3:].tolist() if sun_scale == 0 else None,
                        rel_error_spread=E.std(axis=0).tolist(),
                        sun_visible_fraction=float(np.mean(vis)),
                        Pa_within_2sigma=float(np.mean(np.array(inside)[:, :3])),
                        Pd_within_2sigma=float(np.mean(np.array(inside)[:, 3:])),
                        Pa_sigma_rel_median=np.median(np.array(rel_sig)[:, :3], 0).tolist(),
                        Pd_sigma_rel_median=np.median(np.array(rel_sig)[:, 3:], 0).tolist(),
                        sky_selected=max(set(chosen), key=chosen.count),
                        Pa_completed_sky_rel_error=None if seen is None else seen.tolist(),
                        Pa_rel_error_vs_completed_sky=None
                        if seen is None
                        else ((1 + med[:3]) / (1 + seen) - 1).tolist(),
                        basis_seconds=t_basis,
                        estimate_ms_median=float(np.median(ms)),
                    )
                )
                print(
                    f"{name:9s} {label:10s} {lab:30s} Pa {np.round(100 * med[:3], 2)} "
                    f"Pd {np.round(100 * med[3:], 2)} vis {np.mean(vis):.2f}",
                    flush=True,
                )
    out = ROOT / "results"
    md = _markdown(rows, a, time.perf_counter() - t_start, one_line())
    write_json_atomic(
        out / "estimate_study.json",
        json_safe(
            {  # an undetermined sigma (inf) is written as null
                "machine": one_line(),
                "draws": a.draws,
                "spp": a.spp,
                "seconds": time.perf_counter() - t_start,
                "rows": rows,
            }
        ),
    )
    write_text_atomic(out / "estimate.md", md)
    return 0


def _completed_sky_error(fe, ls, sp, truth) -> np.ndarray | None:
    """The ``Pa`` error of the sky the estimate assumes for this sun (the capture's sky,
    completed where the scene hid it, carried to the sun: ``fe.maps.sky.radiance``) against the
    frame's own sky, per channel; ``None`` for another sky than the scene's or no sky shape.
    No frame can correct it (a scale error of ``c`` is absorbed by ``Pa``): the part of the
    estimate's error that comes from the sky no sample sees (docs/SKIES.md)."""

    if ls.sky is not None or fe.sky != "shape" or not sp.above_horizon or ls.sky_scale <= 0:
        return None
    Pa = horizontal_sky_irradiance(fe.maps.sky.radiance(sp.direction))
    return Pa / (truth["Pa"] / ls.sky_scale) - 1


def _hidden_sky_table(rows, config: str) -> list[str]:
    mine = [r for r in rows if r["config"] == config and r.get("sky") == "hdri"
            and r.get("Pa_completed_sky_rel_error") is not None]  # fmt: skip
    if not mine:
        return []
    L = [
        f"**The sky no sample sees** ({config}, real-sky frames): the `Pa` error of the sky the "
        "estimate assumes (the capture's sky completed where the scene hid it, carried to the "
        "sun) against the frame's sky, and the estimate's error against that sky's own `Pa` "
        "(what is left to the estimator; docs/SKIES.md).",
        "",
        "| state | completed sky's Pa error R G B (%) | estimate's Pa error (%) | "
        "estimate vs the completed sky (%) | largest |",
        "|---|---|---|---|---|",
    ]
    for r in mine:
        v = r["Pa_rel_error_vs_completed_sky"]
        L.append(
            f"| {r['state']} | {_pct3(r['Pa_completed_sky_rel_error'])} | "
            f"{_pct3(r['Pa_rel_error_median'])} | {_pct3(v)} | "
            f"{100 * max(abs(x) for x in v):.1f} |"
        )
    return [*L, ""]


def _pct3(v) -> str:
    return " ".join(f"{100 * x:+.1f}" for x in v)


def _summary(rows, config: str) -> str:
    mine = [r for r in rows if r["config"] == config]
    if not mine:
        return ""
    sunny = [r for r in mine if r["sun_scale"] > 0]
    ok_pa = sum(r["Pa_abs_rel_error_max_channel"] <= 0.02 for r in mine)
    ok_pd = sum(r["Pd_abs_rel_error_max_channel"] <= 0.02 for r in sunny)
    over = [r for r in mine if r["sun_scale"] == 0]
    flagged = sum(r["sun_visible_fraction"] == 0 for r in over)
    return (
        f"**{config}**: Pa within 2 % (every channel) in {ok_pa} of {len(mine)} frames, Pd in "
        f"{ok_pd} of {len(sunny)} frames with sun; overcast frames with `sun_visible = false` "
        f"in every draw: {flagged} of {len(over)}."
    )


def _coverage(rows, config: str) -> str:
    """The σ coverage line over every frame of ``config`` (the goal: ≥ 90 % within 2σ)."""
    mine = [r for r in rows if r["config"] == config]
    out = []
    real = [r for r in mine if r["sky"] != "sunsky"]
    analytic = [r for r in mine if r["sky"] == "sunsky"]
    for label, sel in (("all frames", mine), ("other skies", real), ("sunsky", analytic)):
        if not sel:
            continue
        pa = np.mean([r["Pa_within_2sigma"] for r in sel])
        pd = np.mean([r["Pd_within_2sigma"] for r in sel if r["sun_scale"] > 0] or [np.nan])
        out.append(f"{label} ({len(sel)} frames): Pa {pa:.0%}, Pd {pd:.0%}")
    return f"**σ coverage, {config}** (truth within 2σ, channel-draws): " + "; ".join(out) + "."


def _markdown(rows, a, seconds, machine) -> str:
    L = [
        "# Illumination estimate on path-traced frames",
        "",
        "Made by `python scripts/estimate_study.py`"
        + (f" ({seconds / 60:.0f} min" if seconds else " (")
        + f"{'; ' if seconds else ''}frames cached in `$IBL_DR_CACHE/frames`) on {machine}.",
        f"Frames: Mitsuba path tracing under the state's sky ({a.spp} spp, 1 % sensor noise): "
        "`sunsky` for the embedded sunsky scenes, a CIE overcast sky (a shape their captures "
        "never showed), and for the plaza the real sky of its capture (park.exr) and a real "
        "overcast one (city.exr; docs/SKIES.md); "
        f"{a.draws} draws of 500 samples per frame; the median signed relative error per "
        "channel (R G B, %) and, for the goal (≤ 2 %), the largest |median| over channels. "
        "Overcast rows give `Pd` itself (truth 0) and the share of draws with `sun_visible`. "
        "`2σ`: the share of channel-draws whose truth lies within 2 reported sigmas (Pa / Pd); "
        "`sky`: the sky shape the estimate chose (the captured one, `measured`, or the CIE "
        "overcast one).",
        "",
        *[_summary(rows, c) + "  " for c, _ in CONFIGS],
        "",
        _coverage(rows, CONFIGS[0][0]),
        "",
        *_hidden_sky_table(rows, CONFIGS[0][0]),
        "| scene | state | sky | sun el. | model | Pa error R G B (%) | Pd error R G B (%) | "
        "largest Pa / Pd error (%) | σ Pa R G B (%) | within 2σ Pa / Pd | chosen sky | "
        "sun_visible |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        pd = (
            _pct3(r["Pd_rel_error_median"])
            if r["sun_scale"] > 0
            else "Pd = " + " ".join(f"{x:.3f}" for x in r["Pd_overcast"])
        )
        mx = f"{100 * r['Pa_abs_rel_error_max_channel']:.1f}"
        if r["Pd_abs_rel_error_max_channel"] is not None:
            mx += f" / {100 * r['Pd_abs_rel_error_max_channel']:.1f}"
        L.append(
            f"| {r['scene']} | {r['state']} | {r.get('sky', 'sunsky')} | "
            f"{r['sun_elevation_deg']:.0f}° | {r['config']} | "
            f"{_pct3(r['Pa_rel_error_median'])} | {pd} | {mx} | "
            f"{' '.join(f'{100 * x:.1f}' for x in r.get('Pa_sigma_rel_median', []))} | "
            f"{r.get('Pa_within_2sigma', float('nan')):.2f} / "
            f"{r.get('Pd_within_2sigma', float('nan')):.2f} | {r.get('sky_selected', '')} | "
            f"{r['sun_visible_fraction']:.2f} |"
        )
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
