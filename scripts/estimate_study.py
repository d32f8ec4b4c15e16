#!/usr/bin/env python3
"""Illumination estimate (Pa, Pd) on Mitsuba-path-traced frames of the embedded scenes.

    python scripts/estimate_study.py [--scenes courtyard parking] [--draws 20] [--spp 128]

For each scene: frames at several sun positions and sun/sky scales (a cloud over the sun, an
overcast sky), path-traced by Mitsuba ``sunsky`` with 1 % sensor noise (``ibl_dr.frames``); the
true ``Pa``, ``Pd`` of each state (docs/CONVENTIONS.md). Each frame is estimated ``--draws``
times from 500 random samples by :class:`ibl_dr.perframe.FrameEstimator`, for the 3-term model
(ours; footprint and per-pixel sampling) and the paper's 2-term model (uniform-dome and
sky-shape ``c``). Needs the full offline maps in ``results/offline/<scene>`` (made by
``ibl-dr offline`` or ``scripts/offline_results.py``; run here when missing). Frames are cached
in ``.cache/frames``.

Writes ``results/estimate.md`` and ``results/estimate_study.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ibl_dr.io import write_json_atomic, write_text_atomic  # noqa: E402
from ibl_dr.machine import one_line  # noqa: E402

#: (label, local time, sun_scale, sky_scale) per scene; capture days of the scenes.
STATES = {
    "courtyard": (
        "2026-06-21",
        [
            ("morning", "09:30", 1.0, 1.0),
            ("noon", "13:00", 1.0, 1.0),
            ("afternoon", "17:00", 1.0, 1.0),
            ("evening", "19:30", 1.0, 1.0),
            ("thin cloud", "13:00", 0.5, 1.0),
            ("cloud", "13:00", 0.2, 1.1),
            ("overcast", "13:00", 0.0, 0.6),
        ],
    ),
    "parking": (
        "2026-10-15",
        [
            ("morning", "09:30", 1.0, 1.0),
            ("noon", "13:00", 1.0, 1.0),
            ("afternoon", "15:30", 1.0, 1.0),
            ("thin cloud", "13:00", 0.5, 1.0),
            ("cloud", "13:00", 0.2, 1.1),
            ("overcast", "13:00", 0.0, 0.6),
        ],
    ),
}
CONFIGS = [
    ("3-term, sky shape, footprint", dict(model="3term", sky="shape", sampling="footprint")),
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

    from ibl_dr.frames import SkyState, cached_frame, true_lighting
    from ibl_dr.offline_job import ensure_offline
    from ibl_dr.perframe import FrameEstimator
    from ibl_dr.scene import load_scene
    from ibl_dr.sun import sun_position

    cache = ROOT / ".cache" / "frames"
    cache.mkdir(parents=True, exist_ok=True)
    rows, t_start = [], time.perf_counter()
    for name in a.scenes:
        scene = load_scene(ROOT / "scenes" / name)
        off = ensure_offline(scene, ROOT / "results" / "offline" / name)
        day, states = STATES[name]
        ests = {lab: FrameEstimator(scene, off, **kw) for lab, kw in CONFIGS}
        for label, clock, sun_scale, sky_scale in states:
            when = f"{day}T{clock}:00"
            sp = sun_position(scene.site, when)
            state = SkyState.of_scene(scene, sp.direction, sun_scale=sun_scale, sky_scale=sky_scale)
            truth = true_lighting(state)
            I = cached_frame(scene, label, state, spp=a.spp, cache=cache)
            for lab, fe in ests.items():
                t0 = time.perf_counter()
                fe.estimate(I, when)  # warm: the per-sun basis (timed apart)
                t_basis = time.perf_counter() - t0
                errs, vis, ms = [], [], []
                for _ in range(a.draws):
                    t0 = time.perf_counter()
                    e = fe.estimate(I, when).estimate
                    ms.append(1e3 * (time.perf_counter() - t0))
                    pd = np.where(truth["Pd"] > 0, e.Pd / np.maximum(truth["Pd"], 1e-300) - 1, e.Pd)
                    errs.append(np.concatenate([e.Pa / truth["Pa"] - 1, pd]))
                    vis.append(e.sun_visible)
                E = np.array(errs)
                med = np.median(E, axis=0)
                rows.append(
                    dict(
                        scene=name,
                        state=label,
                        time=when,
                        sun_elevation_deg=sp.elevation_deg,
                        sun_scale=sun_scale,
                        sky_scale=sky_scale,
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
    write_json_atomic(
        out / "estimate_study.json",
        {
            "machine": one_line(),
            "draws": a.draws,
            "spp": a.spp,
            "seconds": time.perf_counter() - t_start,
            "rows": rows,
        },
    )
    md = _markdown(rows, a, time.perf_counter() - t_start, one_line())
    write_text_atomic(out / "estimate.md", md)
    return 0


def _pct3(v) -> str:
    return " ".join(f"{100 * x:+.1f}" for x in v)


def _summary(rows, config: str) -> str:
    mine = [r for r in rows if r["config"] == config]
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


def _markdown(rows, a, seconds, machine) -> str:
    L = [
        "# Illumination estimate on path-traced frames",
        "",
        "Made by `python scripts/estimate_study.py`"
        + (f" ({seconds / 60:.0f} min" if seconds else " (")
        + f"{'; ' if seconds else ''}frames cached in `.cache/frames`) on {machine}.",
        f"Frames: Mitsuba `sunsky`, {a.spp} spp, 1 % sensor noise; {a.draws} draws of 500 "
        "samples per frame; the median signed relative error per channel (R G B, %) and, for "
        "the goal (≤ 2 %), the largest |median| over channels. Overcast rows give `Pd` "
        "itself (truth 0) and the share of draws with `sun_visible`.",
        "",
        *[_summary(rows, c) + "  " for c, _ in CONFIGS],
        "",
        "| scene | state | sun el. | model | Pa error R G B (%) | Pd error R G B (%) | "
        "largest Pa / Pd error (%) | sun_visible |",
        "|---|---|---|---|---|---|---|---|",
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
            f"| {r['scene']} | {r['state']} | {r['sun_elevation_deg']:.0f}° | {r['config']} | "
            f"{_pct3(r['Pa_rel_error_median'])} | {pd} | {mx} | "
            f"{r['sun_visible_fraction']:.2f} |"
        )
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
