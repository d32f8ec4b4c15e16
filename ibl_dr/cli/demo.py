"""``ibl-dr demo``: the whole system from nothing on the default scene, with an HTML report.

1. The offline maps of the scene (``ibl-dr offline``; kept in ``results/offline/<scene>`` and
   reused while they match the scene and the package).
2. A short day sequence (``ibl-dr sequence``): the sun moving for 45 minutes, a cloud passing —
   the clearness of a real TMY3 day — path-traced by Mitsuba with sensor noise.
3. The replay (``ibl-dr replay``): per frame estimate, plan, per-sun maps when the sun moved,
   probes, render, composite; a few frames compared with path-traced references.
4. ``report.html``: the augmented frames beside the references, ``Pa``/``Pd`` over time against
   the truth, the errors, the timings (:mod:`ibl_dr.sequence.report`).

Everything goes to ``out`` (default ``results/demo``): ``sequence/``, ``replay/``,
``report.html`` with its plots, and ``demo.json`` (the stage timings and the replay summary).
"""

from __future__ import annotations

import datetime as dt
import sys
import time
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

from ibl_dr.cli.offline import ensure_offline
from ibl_dr.core.io import json_safe, write_json_atomic
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import default_offline_dir, default_output_dir
from ibl_dr.scene.spec import load_scene
from ibl_dr.sequence.folder import generate, truth_of
from ibl_dr.sequence.replay import ReplayOptions, replay
from ibl_dr.sequence.report import write_report

#: The demo's sequence: the courtyard's capture day, 14:05–14:50 local time, 30 frames (93 s
#: apart, the sun ~0.3° per frame): the clearness of Sand Point's 12 May (pvlib 703165TY.csv,
#: solar day 132) has the sun coming out of a thick cloud then (beam clearness 0.13 → 0.57,
#: diffuse 5.2 → 3.4 × the clear sky's).
DEFAULTS = dict(frames=30, start="14:05", end="14:50", day=132, spp=16)
#: The demo's scene and output folder.
DEFAULT_SCENE, DEFAULT_OUT = "scenes/courtyard", default_output_dir("demo")
#: Under a real captured sky (``[capture.truth] sky = "hdri"``) the window is instead the
#: minutes before the capture: the sky map turned with the sun then stays a real sky (its glow
#: around a sun within a few degrees of where it was captured), not one whose sun has left it.
HDRI_WINDOW_MIN = 45


def sequence_window(scene, start=None, end=None) -> tuple[str, str]:
    """``(start, end)`` local clock times (HH:MM) of the demo's sequence: the given ones, else
    :data:`DEFAULTS`', or for a real-sky scene the :data:`HDRI_WINDOW_MIN` minutes that end at
    its capture time."""
    if start is None and end is None and scene.capture.truth.get("sky") == "hdri":
        t1 = scene.capture.time.astimezone(ZoneInfo(scene.site.timezone))
        t0 = t1 - dt.timedelta(minutes=HDRI_WINDOW_MIN)
        if t0.date() == t1.date():
            return t0.strftime("%H:%M"), t1.strftime("%H:%M")
    return start or DEFAULTS["start"], end or DEFAULTS["end"]


def _eval_indices(seq, n: int) -> list[int]:
    """``n`` frames to compare with references: the cloudiest, the sunniest, and evenly
    spaced ones in between (by index)."""
    idx = [e.index for e in seq.frames]
    k = np.array([truth_of(seq, i)["sun_scale"] for i in idx])
    pick = list(dict.fromkeys([idx[int(np.argmin(k))], idx[int(np.argmax(k))]]))
    for j in np.linspace(0, len(idx) - 1, max(n, 2)).round().astype(int):
        if len(pick) >= n:
            break
        if idx[j] not in pick:
            pick.append(idx[j])
    return sorted(pick[:n])


def run_demo(out=DEFAULT_OUT, *, scene_path=DEFAULT_SCENE, frames=None,
             start=None, end=None, day=None, spp=None, n_eval: int = 3, workers=None,
             progress: bool = True) -> dict:  # fmt: skip
    """Run the demo (module docstring) into ``out``; returns ``demo.json``'s content."""
    p = dict(DEFAULTS)
    p.update({k: v for k, v in dict(frames=frames, start=start, end=end, day=day,
                                    spp=spp).items() if v is not None})  # fmt: skip
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(scene_path)
    p["start"], p["end"] = sequence_window(scene, start, end)
    timings = {}
    t = time.perf_counter()
    off = ensure_offline(scene, default_offline_dir(scene.name), profile="pipeline")
    timings["offline maps"] = time.perf_counter() - t
    t = time.perf_counter()
    seq = generate(scene_path, out / "sequence", frames=p["frames"], start=p["start"],
                   end=p["end"], day=p["day"], spp=p["spp"], workers=workers,
                   progress=progress)  # fmt: skip
    timings["sequence (Mitsuba frames)"] = time.perf_counter() - t
    t = time.perf_counter()
    opts = ReplayOptions(every=max(1, p["frames"] // 6), evaluate_at=_eval_indices(seq, n_eval))
    rep = replay(scene_path, out / "sequence", out / "replay", opts, offline=off,
                 progress=progress)  # fmt: skip
    total = time.perf_counter() - t
    timings["replay"] = total - rep["evaluation_seconds"]
    timings["references and ΔE2000"] = rep["evaluation_seconds"]
    t = time.perf_counter()
    g = seq.meta["generator"]
    meta = {
        "scene": scene.name,
        "machine": one_line(),
        "command": "ibl-dr " + " ".join(sys.argv[1:])
        if Path(sys.argv[0]).name == "ibl-dr"
        else "ibl-dr demo",
        "sequence": f"{len(seq)} frames, {g['date']} {g['start']}–{g['end']} local time, "
        f"{p['spp']} spp; sun and sky from the clearness of {g['weather_site']} "
        f"({g['weather_file']}), solar day {g['weather_day_of_year']}",
    }
    write_report(out, replay_dir=out / "replay", summary=rep, timings=timings, meta=meta)
    timings["report"] = time.perf_counter() - t
    result = json_safe({**meta, "timings_s": timings, "seconds": sum(timings.values()),
                        "replay": rep})  # fmt: skip
    write_json_atomic(out / "demo.json", result)
    return result


def command(args) -> int:
    """``ibl-dr demo``: run the demo; print where the report went, the replay's error, timings."""
    r = run_demo(
        args.out, scene_path=args.scene, frames=args.frames, spp=args.spp, start=args.start,
        end=args.end, workers=args.workers, progress=not args.quiet,
    )  # fmt: skip
    rp = r["replay"]
    print(
        f"demo: {r['seconds'] / 60:.1f} min → {Path(args.out) / 'report.html'}; replay "
        f"{rp['processed']} frames, Pa error median {100 * (rp['Pa_rel_error_median'] or 0):.1f} %"
    )
    for k, v in r["timings_s"].items():
        print(f"  {k:28s} {v:7.1f} s")
    return 0
