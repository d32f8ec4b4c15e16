#!/usr/bin/env python3
"""Irradiance-volume accuracy against Mitsuba, and the per-frame update cost.

    python scripts/volume_study.py [--scenes courtyard parking] [--vertices 1000] [--spp 16384]

For each scene and two sun positions (the capture's and one later in the day), the probes are
fed by the relit albedo env map (offline maps in ``results/offline/<scene>``) under the true
``Pa``, ``Pd`` of the ``sunsky`` state; their irradiance at the virtual object's vertices (those
at or above the probe region's floor, for the vertex normals) is compared with Mitsuba's
ground truth of the same light — sky plus sun and sky reflected by the real scene, direct sun
excluded (:func:`ibl_dr.evaluate.metrics.secondary_irradiance_truth`) — over probe spacings,
direction counts ``M``, the 2-/3-term relighting and the sky model. The ground truth's own Monte
Carlo noise is reported beside each error (``gt_noise``: the mean relative standard error × √(2/π),
the mean |error| pure noise would give).

Writes ``results/volume.md``, ``results/volume_study.json`` and ``results/volume_spacing.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from ibl_dr.cli.offline import ensure_offline
from ibl_dr.evaluate.frames import true_lighting
from ibl_dr.evaluate.metrics import secondary_irradiance_truth
from ibl_dr.evaluate.skies import sky_state
from ibl_dr.lighting import relight as RL
from ibl_dr.lighting import volume as V
from ibl_dr.offline import transport as O
from ibl_dr.scene.spec import load_scene, virtual_mesh
from ibl_dr.scene.sun import sun_position

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ibl_dr.core.io import write_figure, write_json_atomic, write_text_atomic  # noqa: E402
from ibl_dr.core.machine import one_line  # noqa: E402

LATER = {"courtyard": "2026-06-21T17:00:00", "parking": "2026-10-15T14:00:00",
         "plaza": "2026-04-10T18:54:00"}  # fmt: skip
SPACINGS = (0.125, 0.25, 0.5, 1.0)
DIRECTIONS = (128, 256, 512, 1024)


def _local_iso(when, tz: str) -> str:
    """``when`` as local ISO 8601 at the site (a string without offset is local already)."""
    import pandas as pd

    ts = pd.Timestamp(when)
    return (ts.tz_convert(tz) if ts.tzinfo else ts).isoformat()


def _vertices(scene, n: int):

    pts, nrm = [], []
    for obj in scene.virtual_objects:
        m = virtual_mesh(obj)
        keep = m.vertices[:, 1] >= scene.probes.min_m[1]
        pts.append(m.vertices[keep])
        nrm.append(m.normals[keep])
    p, q = np.concatenate(pts), np.concatenate(nrm)
    pick = np.random.default_rng(0).choice(len(p), size=min(n, len(p)), replace=False)
    return p[pick], q[pick]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["courtyard", "parking", "plaza"])
    ap.add_argument("--vertices", type=int, default=1000)
    ap.add_argument("--spp", type=int, default=16384)
    a = ap.parse_args(argv)

    rows, t_start = [], time.perf_counter()
    for name in a.scenes:
        scene = load_scene(ROOT / "scenes" / name)
        off = ensure_offline(scene, ROOT / "results" / "offline" / name)
        maps = RL.load_envmaps(off)
        H, W = maps.surface.shape
        ms = O.real_scene(scene)
        _, far = O.footprint_distance_range(scene, height=H, width=W, mscene=ms)
        p, n = _vertices(scene, a.vertices)
        relighters = {
            (sky, model): RL.SunRelighter(scene, maps, sky=sky, model=model)
            for sky in ("shape", "uniform")
            for model in ("3term", "2term")
        }
        layouts = {}
        for when in (scene.capture.time, LATER[name]):
            sp = sun_position(scene.site, when)
            when = _local_iso(when, scene.site.timezone)
            state = sky_state(scene, sp.direction)
            truth = true_lighting(state)
            t0 = time.perf_counter()
            E_gt, se = secondary_irradiance_truth(scene, state, p, n, spp=a.spp)
            t_gt = time.perf_counter() - t0
            noise = float(np.mean(se / E_gt) * np.sqrt(2 / np.pi))
            for (sky, model), rl in relighters.items():
                t0 = time.perf_counter()
                basis = rl.basis(sp.direction)
                t_basis = time.perf_counter() - t0
                grid = [(0.25, M) for M in DIRECTIONS] + [(s, 512) for s in SPACINGS if s != 0.25]
                if (sky, model) != ("shape", "3term"):
                    grid = [(0.25, 512)]
                for spacing, M in grid:
                    key = (spacing, M)
                    if key not in layouts:
                        reg = dataclasses.replace(scene.probes, spacing_m=(spacing,) * 3)
                        t0 = time.perf_counter()
                        layouts[key] = (
                            V.probe_layout(scene, maps.surface_id, far, region=reg, M=M, mscene=ms),
                            time.perf_counter() - t0,
                        )
                    lay, t_layout = layouts[key]
                    t0 = time.perf_counter()
                    vol = V.IrradianceVolume(lay, basis)
                    t_AB = time.perf_counter() - t0
                    vol.update(truth["Pa"], truth["Pd"])
                    E = vol.irradiance(p, n)
                    rel = np.abs(E - E_gt) / E_gt
                    rows.append(
                        dict(
                            scene=name,
                            time=when,
                            sun_elevation_deg=sp.elevation_deg,
                            sky=sky,
                            model=model,
                            spacing_m=spacing,
                            M=M,
                            probes=lay.n_probes,
                            probes_inside_geometry=int((~lay.valid).sum()),
                            vertices=len(p),
                            mean_rel_error=float(rel.mean()),
                            mean_rel_error_rgb=rel.mean(axis=0).tolist(),
                            mean_signed_rel_error_rgb=np.mean((E - E_gt) / E_gt, axis=0).tolist(),
                            p95_rel_error=float(np.quantile(rel, 0.95)),
                            gt_noise=noise,
                            gt_seconds=t_gt,
                            basis_seconds=t_basis,
                            layout_seconds=t_layout,
                            AB_seconds=t_AB,
                        )
                    )
                    r = rows[-1]
                    print(
                        f"{name} {when} {sky}/{model} spacing {spacing} M {M}: "
                        f"{100 * r['mean_rel_error']:.2f} % (GT noise {100 * noise:.2f} %)",
                        flush=True,
                    )
    out = ROOT / "results"
    write_json_atomic(out / "volume_study.json", {"machine": one_line(), "rows": rows, **vars(a)})
    write_text_atomic(out / "volume.md", _markdown(rows, a, time.perf_counter() - t_start))
    _plot(rows, out / "volume_spacing.png")
    return 0


def _markdown(rows, a, seconds) -> str:
    L = [
        "# Irradiance volume against Mitsuba",
        "",
        f"Made by `python scripts/volume_study.py` ({seconds / 60:.0f} min) on {one_line()}.",
        f"Probe irradiance (trilinear SH9, true Pa/Pd) at {a.vertices} vertices of the virtual "
        f"object vs Mitsuba ({a.spp} spp per vertex and light; direct sun excluded). "
        "`GT noise`: the mean |error| the reference's own noise alone would give.",
        "",
        "| scene | time | sky | relight | spacing (m) | M | probes (inside) | mean rel. error | "
        "R G B signed (%) | p95 | GT noise |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sg = " ".join(f"{100 * x:+.1f}" for x in r["mean_signed_rel_error_rgb"])
        L.append(
            f"| {r['scene']} | {r['time']} | {r['sky']} | {r['model']} | {r['spacing_m']} | "
            f"{r['M']} | {r['probes']} ({r['probes_inside_geometry']}) | "
            f"{100 * r['mean_rel_error']:.2f} % | {sg} | {100 * r['p95_rel_error']:.1f} % | "
            f"{100 * r['gt_noise']:.2f} % |"
        )
    return "\n".join(L) + "\n"


def _plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for (scene, when), grp in _groups(rows).items():
        g = sorted(grp, key=lambda r: r["spacing_m"])
        ax.plot(
            [r["spacing_m"] for r in g],
            [100 * r["mean_rel_error"] for r in g],
            "o-",
            label=f"{scene} {when[11:16]}",
        )
    ax.axhline(3.0, color="grey", ls="--", lw=1)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("probe spacing (m)")
    ax.set_ylabel("mean |ΔE|/E at vertices (%)")
    ax.legend(fontsize=8)
    ax.set_title(f"irradiance volume vs Mitsuba (3 % goal dashed) — {one_line()}", fontsize=7)
    fig.tight_layout()
    write_figure(path, fig)


def _groups(rows):
    out = {}
    for r in rows:
        if r["sky"] == "shape" and r["model"] == "3term" and r["M"] == 512:
            out.setdefault((r["scene"], r["time"]), []).append(r)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
