#!/usr/bin/env python3
"""Run the full offline stage on the embedded scenes and record its numbers in results/.

    python scripts/offline_results.py [--scenes courtyard parking] [--no-adam]

Writes ``results/offline.md`` (the table quoted in the README), ``results/offline_<scene>.json``
(the offline.json of each run) and ``results/albedo_convergence_<scene>.{csv,png}``; the maps
themselves go to ``results/offline/<scene>/`` (not committed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ibl_dr.cli.offline import run_offline  # noqa: E402
from ibl_dr.core.io import write_json_atomic, write_text_atomic  # noqa: E402
from ibl_dr.core.machine import one_line  # noqa: E402


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.2f} %"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["courtyard", "parking"])
    ap.add_argument("--no-adam", action="store_true", help="skip the prb + Adam comparison")
    a = ap.parse_args(argv)
    results = ROOT / "results"
    reps = {}
    for name in a.scenes:
        t0 = time.perf_counter()
        rep = run_offline(
            ROOT / "scenes" / name,
            results / "offline" / name,
            profile="full",
            progress=True,
            use_cache=False,
            results_dir=results,
            compare_adam=not a.no_adam,
        )
        rep["wall_seconds"] = round(time.perf_counter() - t0, 1)
        write_json_atomic(results / f"offline_{name}.json", rep)
        reps[name] = rep
    cmd = "python scripts/offline_results.py" + (" --no-adam" if a.no_adam else "")
    lines = [
        "# Offline stage on the embedded scenes",
        "",
        f"Made by `{cmd}` on {one_line()}.",
        "Errors are against the scenes' ground truth (footprint-averaged true albedo; sky weight "
        "path-traced by Mitsuba and smoothed by the same edge-aware filter).",
        "",
        "| figure | " + " | ".join(reps) + " |",
        "|---|" + "---|" * len(reps),
    ]

    def row(label, fn):
        vals = []
        for rep in reps.values():
            try:
                vals.append(fn(rep))
            except (KeyError, TypeError):
                vals.append("–")
        lines.append(f"| {label} | " + " | ".join(vals) + " |")

    row(
        "albedo, naive division: mean abs. rel. error",
        lambda r: _pct(r["albedo"]["naive"]["mean_abs_rel_error"]),
    )
    row(
        "albedo, naive division: median / p90 in shadow",
        lambda r: (
            f"{_pct(r['albedo']['naive']['median_abs_rel_error'])} / "
            f"{_pct(r['albedo']['naive']['p90_abs_rel_error_in_shadow'])}"
        ),
    )
    row(
        "albedo, inverse GI (ratio): mean abs. rel. error (goal ≤ 2 %)",
        lambda r: _pct(r["albedo"]["inverse_gi"]["mean_abs_rel_error"]),
    )
    row(
        "albedo, inverse GI (ratio): seconds / iterations (goal ≤ 60 s)",
        lambda r: (
            f"{r['albedo']['inverse_gi']['seconds']:.1f} s / "
            f"{r['albedo']['inverse_gi']['iterations']}"
        ),
    )
    row(
        "albedo, inverse GI (prb + Adam, same budget): error / s / iterations",
        lambda r: (
            f"{_pct(r['albedo']['inverse_gi_adam']['mean_abs_rel_error'])} / "
            f"{r['albedo']['inverse_gi_adam']['seconds']:.1f} s / "
            f"{r['albedo']['inverse_gi_adam']['iterations']}"
        ),
    )
    for sky in ("uniform", "sky_shape"):
        row(
            f"sky weight ({sky}): fast vs path-traced, mean abs. (goal ≤ 1 %)",
            lambda r, k=sky: _pct(r["sky_weight"][k]["fast_vs_gt_mean_abs_error"]),
        )
        row(
            f"sky weight ({sky}): visibility only vs path-traced, mean abs.",
            lambda r, k=sky: _pct(r["sky_weight"][k]["visibility_vs_gt_mean_abs_error"]),
        )
        row(
            f"sky weight ({sky}): seconds fast / path-traced (spp)",
            lambda r, k=sky: (
                f"{r['sky_weight'][k]['fast_seconds']:.1f} / "
                f"{r['sky_weight'][k]['gt_seconds']:.1f} "
                f"({r['sky_weight'][k]['gt_spp']})"
            ),
        )
    row(
        "normals, two-pass GL vs ray cast: mean angle (goal ≤ 1°)",
        lambda r: f"{r['normals']['two_pass_mean_angle_deg']:.4f}°",
    )
    row("sun: detected vs solar model", lambda r: f"{r['sun']['detection_vs_model_deg']:.3f}°")
    row(
        "sun: Pd (RGB), source",
        lambda r: (
            "(" + ", ".join(f"{x:.3f}" for x in r["sun"]["Pd"]) + ") " + r["sun"]["Pd_source"]
        ),
    )
    row(
        "sky: Pa (RGB); fitted turbidity",
        lambda r: (
            "(" + ", ".join(f"{x:.3f}" for x in r["sky"]["Pa"]) + f"); {r['sky']['fit_turbidity']}"
        ),
    )
    steps = sorted({k for r in reps.values() for k in r["timings_s"]})
    for k in steps:
        row(f"time: {k}", lambda r, k=k: f"{r['timings_s'].get(k, float('nan')):.2f} s")
    row("time: whole run", lambda r: f"{r['wall_seconds']:.0f} s")
    lines += ["", "Convergence curves: `albedo_convergence_<scene>.png` / `.csv`.", ""]
    write_text_atomic(results / "offline.md", "\n".join(lines))
    print("\n".join(lines))
    print(json.dumps({k: r["albedo"]["inverse_gi"]["mean_abs_rel_error"] for k, r in reps.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
