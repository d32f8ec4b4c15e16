#!/usr/bin/env python3
"""Stratified against independent samples: the noise each path-traced term reaches per second.

    python scripts/sampling_study.py [--out results/sampling.md] [--scene courtyard]

1. **Camera frames** (:func:`ibl_dr.evaluate.frames.render_frame`): the demo's sunniest and
   cloudiest frames (``ibl-dr demo``'s sequence), sun and sky rendered light by light, with
   Mitsuba's ``independent`` and ``multijitter`` samplers at several samples per light, against
   a converged render of the same frame (``--ref-spp`` per light, independent); the noise is the
   RMS and median of the per-pixel relative luminance error over the lit pixels, the bias the
   relative error of their sum.
2. **Hemisphere irradiance** (:func:`ibl_dr.mitsuba.wrappers.hemisphere_irradiance`) at the
   estimator's candidates (the sun bounce ``b`` and the sky weight ``c`` of the capture's sun):
   independent and stratified rays against a stratified reference (``--ref-hemi`` rays), with the
   calibration of the reported standard error (RMS of error / SE; 1 when it is right).

The references' own noise is in every figure (stated per table). Needs the scene's offline maps
(``ibl-dr offline SCENE --profile pipeline``). Timings are warm (kernels compiled) and name
the machine.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ibl_dr.cli.demo import DEFAULTS
from ibl_dr.cli.offline import ensure_offline
from ibl_dr.core.io import write_text_atomic
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import default_offline_dir
from ibl_dr.evaluate.frames import render_frame
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.perframe.samples import sun_emitter_dict
from ibl_dr.scene.spec import load_scene
from ibl_dr.sequence.folder import plan_day

Y = np.array([0.2126, 0.7152, 0.0722])


def frame_noise(I, ref) -> dict:
    r = ref @ Y
    lit = r > 1e-3 * r.max()
    e = (I @ Y - r)[lit] / r[lit]
    bias = (I @ Y)[lit].sum() / r[lit].sum() - 1
    return {"rms": np.sqrt(np.mean(e**2)), "median": np.median(np.abs(e)), "bias": bias}


def timed(f):
    f()  # compiles
    t = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t


def frames_table(scene, ref_spp: int) -> list[str]:
    specs, _ = plan_day(scene, frames=DEFAULTS["frames"], start=DEFAULTS["start"],
                        end=DEFAULTS["end"], day=DEFAULTS["day"])  # fmt: skip
    picks = {"sunniest": max(specs, key=lambda s: s.state.sun_scale),
             "cloudiest": min(specs, key=lambda s: s.state.sun_scale)}  # fmt: skip
    rows = ["| frame | sampler | spp (sun + sky) | s | noise RMS | median | bias |",
            "|---|---|---|---:|---:|---:|---:|"]  # fmt: skip
    for label, spec in picks.items():
        ref = render_frame(scene, spec.state, spp=2 * ref_spp, seed=99, sampler="independent")
        for sampler, spp in (("independent", 32), ("multijitter", 32), ("multijitter", 16)):
            I, dt = timed(lambda sp=sampler, n=spp, st=spec.state: render_frame(
                scene, st, spp=n, seed=1, sampler=sp))  # fmt: skip
            q = frame_noise(I, ref)
            rows.append(f"| {label} (sun × {spec.state.sun_scale:.2f}) | {sampler} | "
                        f"{spp // 2} + {spp // 2} | {dt:.2f} | {100 * q['rms']:.1f} % | "
                        f"{100 * q['median']:.1f} % | {100 * q['bias']:+.2f} % |")  # fmt: skip
    return rows


def hemisphere_table(scene, off: Path, ref_rays: int) -> list[str]:
    fe = FrameEstimator(scene, off)
    maps = fe.maps
    l = fe.sun_at(scene.capture.time).direction
    p, n = maps.position[fe.rows, fe.cols], maps.normal[fe.rows, fe.cols]
    sun_scene, _ = maps.albedo_env.scene(scene, sun_emitter_dict(l, (1.0, 1.0, 1.0)))
    shape = maps.sky.shape(l).astype(np.float32)
    sky_scene, _ = maps.albedo_env.scene(scene, R.envmap_emitter_dict(shape))
    rows = ["| term | rays | sampling | s | noise RMS | RMS(error / SE) R G B |",
            "|---|---:|---|---:|---:|---|"]  # fmt: skip
    for term, ms in (("b (sun bounce)", sun_scene), ("c (sky weight)", sky_scene)):
        ref = np.mean([R.hemisphere_irradiance(ms, p, n, spp=ref_rays, seed=100 + k)[0]
                       for k in range(2)], axis=0)  # fmt: skip
        lit = ref @ Y > 1e-3 * (ref @ Y).max()
        for spp, strat in ((2048, False), (512, False), (2048, True), (512, True), (64, True)):
            (E, se), dt = timed(lambda s=spp, st=strat, ms=ms: R.hemisphere_irradiance(
                ms, p, n, spp=s, seed=7, stratified=st))  # fmt: skip
            e = (E @ Y - ref @ Y)[lit] / (ref @ Y)[lit]
            z = np.sqrt(np.mean(((E - ref)[lit] / se[lit]) ** 2, axis=0))
            rows.append(f"| {term} | {spp} | {'stratified' if strat else 'independent'} | "
                        f"{dt:.2f} | {100 * np.sqrt(np.mean(e**2)):.2f} % | "
                        f"{' '.join(f'{v:.2f}' for v in z)} |")  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="scenes/courtyard")
    ap.add_argument("--offline", help="offline maps (default results/offline/<scene>)")
    ap.add_argument("--out", default="results/sampling.md")
    ap.add_argument("--ref-spp", type=int, default=256, help="reference frame spp per light")
    ap.add_argument("--ref-hemi", type=int, default=8192, help="reference rays per candidate")
    a = ap.parse_args()
    scene = load_scene(a.scene)
    off = Path(a.offline) if a.offline else default_offline_dir(scene.name)
    ensure_offline(scene, off, profile="pipeline")
    t0 = time.perf_counter()
    text = [
        "# Stratified against independent samples",
        "",
        f"Made by `python scripts/sampling_study.py` on {one_line()}; scene {scene.name}. "
        "Timings warm (kernels compiled), one run each.",
        "",
        f"## Camera frames (640×480, path depth 8; reference {a.ref_spp} + {a.ref_spp} "
        "independent samples, whose own noise is ≈ ¼ of the 32-spp rows')",
        "",
        *frames_table(scene, a.ref_spp),
        "",
        f"## Hemisphere irradiance at the estimator's 4096 candidates (reference 2 × "
        f"{a.ref_hemi} stratified rays)",
        "",
        *hemisphere_table(scene, off, a.ref_hemi),
        "",
        f"Total {time.perf_counter() - t0:.0f} s.",
        "",
    ]
    write_text_atomic(Path(a.out), "\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
