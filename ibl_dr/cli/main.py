"""``ibl-dr`` command line.

    ibl-dr [--variant V] [--debug] COMMAND ...

Commands: ``env`` (back ends in use), ``info SCENE`` (validate a scene and summarise it),
``solar`` (sun position for a site and time), ``offline SCENE`` (the offline maps),
``estimate SCENE FRAME`` (Pa, Pd of one camera frame), ``sun HDRI`` (the sun in a capture),
``preview SCENE --out DIR`` (G-buffers of the env map and the camera, a path-traced view of the
scene under its capture lighting, a contact sheet and ``preview.json``), ``render``,
``evaluate SCENE`` (against path-traced references), ``study`` (accuracy against time),
``bench``.

Errors in the input exit with status 2 and one line naming the file/key; ``--debug`` shows the
traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import ibl_dr
from ibl_dr.core import backend
from ibl_dr.core.paths import default_offline_dir, default_output_dir

log = logging.getLogger("ibl_dr")

#: The embedded scenes the study runs on by default.
DEFAULT_STUDY_SCENES = ["scenes/courtyard", "scenes/parking"]


def _cmd_env(args) -> int:
    mi = backend.mitsuba(args.variant)
    import drjit as dr

    info = {
        "ibl_dr": ibl_dr.__version__,
        "mitsuba": mi.__version__,
        "drjit": dr.__version__,
        "variant": backend.active_variant(),
        "DRJIT_LIBLLVM_PATH": os.environ.get("DRJIT_LIBLLVM_PATH"),
        "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM"),
        "cuda_usable": bool(dr.has_backend(dr.JitBackend.CUDA)),
        "threads": dr.thread_count(),
    }
    print(json.dumps(info, indent=2))
    return 0


def _cmd_info(args) -> int:
    from ibl_dr.core.exr import exr_info
    from ibl_dr.scene.spec import load_scene, probe_grid_coverage
    from ibl_dr.scene.sun import sun_position

    s = load_scene(args.scene)
    sp = sun_position(s.site, s.capture.time)
    cap = exr_info(s.capture.file)
    out = {
        "name": s.name,
        "file": str(s.file),
        "site": {
            "latitude_deg": s.site.latitude_deg,
            "longitude_deg": s.site.longitude_deg,
            "timezone": s.site.timezone,
        },
        "capture": {
            "file": str(s.capture.file),
            "width": cap["width"],
            "height": cap["height"],
            "time_utc": s.capture.time.isoformat(),
            "sun_elevation_deg": round(sp.elevation_deg, 3),
            "sun_azimuth_deg": round(sp.azimuth_deg, 3),
            "sun_above_horizon": sp.above_horizon,
        },
        "camera": {
            "resolution": list(s.camera.resolution),
            "vfov_deg": round(s.camera.vfov_deg, 3),
        },
        "surfaces": [
            {
                "name": x.name,
                "diffuse": x.diffuse,
                "geometry": x.primitive.kind if x.primitive else str(x.mesh_file.name),
            }
            for x in s.surfaces
        ],
        "virtual_objects": [_mesh_summary(v.name, v.mesh_file) for v in s.virtual_objects],
        "probe_grid": list(s.probes.grid_shape()),
    }
    for v, n_out in zip(out["virtual_objects"], probe_grid_coverage(s).values(), strict=True):
        v["vertices_outside_probe_grid"] = n_out  # their ambient is clamped to the grid
    if s.capture.resolution and tuple(s.capture.resolution) != (cap["width"], cap["height"]):
        raise ValueError(
            f"{s.file}: capture.resolution {list(s.capture.resolution)} does not "
            f"match {s.capture.file.name} ({cap['width']}×{cap['height']})"
        )
    print(json.dumps(out, indent=2))
    return 0


def _mesh_summary(name: str, path) -> dict:
    """A virtual object's mesh as loaded (``load_mesh`` refuses a missing, empty or all-degenerate
    one by name): counts, degenerate/duplicate faces (the renderer drops them), watertightness
    (a caster that is not closed casts through a shadow map, not a shadow volume)."""
    from ibl_dr.core.mesh_io import load_mesh, mesh_report

    r = mesh_report(load_mesh(path))
    return {
        "name": name,
        "mesh": str(path),
        "vertices": r.n_vertices,
        "faces": r.n_faces,
        "degenerate_faces": r.n_degenerate,
        "duplicate_faces": r.n_duplicate,
        "watertight": r.watertight,
        "shadows": "shadow volume" if r.watertight else "repair (trimesh), else a shadow map",
    }


def _cmd_solar(args) -> int:
    from ibl_dr.scene.sun import Site, sun_position

    site = Site(latitude_deg=args.lat, longitude_deg=args.lon, timezone=args.timezone)
    sp = sun_position(site, args.time)
    out = {
        "time_utc": sp.time_utc.isoformat(),
        "elevation_deg": sp.elevation_deg,
        "apparent_elevation_deg": sp.apparent_elevation_deg,
        "azimuth_deg": sp.azimuth_deg,
        "above_horizon": sp.above_horizon,
        "direction": sp.direction.tolist() if sp.above_horizon else None,
    }
    print(json.dumps(out, indent=2))
    return 0


def _cmd_preview(args) -> int:
    from ibl_dr.cli.preview import run_preview

    summary = run_preview(Path(args.scene), Path(args.out), spp=args.spp, progress=not args.quiet)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_offline(args) -> int:
    from ibl_dr.cli.offline import run_offline

    rep = run_offline(
        Path(args.scene),
        Path(args.out) if args.out else None,
        profile="quick" if args.quick else (args.profile or "full"),
        progress=not args.quiet,
        use_cache=not args.no_cache,
        results_dir=Path(args.results) if args.results else None,
        compare_adam=args.compare_adam,
    )
    keys = (
        "scene",
        "profile",
        "cached",
        "sun",
        "sky",
        "albedo",
        "sky_weight",
        "normals",
        "timings_s",
    )
    short = {k: rep[k] for k in keys if k in rep}
    if "albedo" in short:  # the per-iteration curves stay in offline.json
        short["albedo"] = {
            m: {k: v for k, v in r.items() if k != "history"} for m, r in short["albedo"].items()
        }
    print(json.dumps(short, indent=2))
    return 0


def _format_rgb(x, sigma) -> str:
    """``R 0.1234 ± 0.0012  G …  B …`` (an undetermined sigma prints as ``inf``)."""
    return "  ".join(f"{ch} {v:.5g} ± {s:.2g}" for ch, v, s in zip("RGB", x, sigma, strict=True))


def _frame_args(args):
    """``(scene, offline folder, time, frame)`` of a command on one camera frame (``scene``,
    ``frame``, ``--offline``, ``--time``); the frame must have the camera's size."""
    from ibl_dr.perframe.frame_io import read_frame
    from ibl_dr.scene.spec import load_scene
    from ibl_dr.scene.sun import parse_time

    scene = load_scene(args.scene)
    offline = Path(args.offline) if args.offline else default_offline_dir(scene.name)
    when = parse_time(args.time, scene.site) if args.time is not None else scene.capture.time
    w, h = scene.camera.resolution
    return scene, offline, when, read_frame(args.frame, expect_hw=(h, w))


def _cmd_estimate(args) -> int:
    from ibl_dr.core.io import json_safe
    from ibl_dr.perframe.estimator import FrameEstimator

    scene, offline, when, frame = _frame_args(args)
    fe = FrameEstimator(
        scene,
        offline,
        n_samples=args.samples,
        model=args.model,
        sky=args.sky,
        seed=args.seed,
    )
    r = fe.estimate(frame, when)
    e = r.estimate
    if args.json:
        out = r.to_json()
        out.update(frame=str(frame.path), frame_source=frame.source, scene=scene.name)
        out["offline"] = str(offline)
        print(json.dumps(json_safe(out), indent=2, allow_nan=False))
        return 0
    sun = r.sun
    where = "above" if sun.above_horizon else "below"
    print(f"scene {scene.name}, frame {frame.path} ({frame.source}), time {r.time_utc.isoformat()}")
    print(
        f"sun: elevation {sun.elevation_deg:.3f}°, azimuth {sun.azimuth_deg:.3f}° "
        f"({where} the horizon)"
    )
    print(f"model {e.model}, sky weight {r.sky}, {len(r.rows)} samples, {e.n_used} used")
    print(f"Pa  {_format_rgb(e.Pa, e.Pa_sigma)}")
    print(f"Pd  {_format_rgb(e.Pd, e.Pd_sigma)}")
    print(f"sun_visible {e.sun_visible}")
    print(f"condition number {e.condition_number:.3g}")
    print(f"outlier fraction {e.outlier_fraction:.3f}")
    print(f"reason: {e.reason}")
    return 0


def _cmd_sun(args) -> int:
    from ibl_dr.offline.capture_sun import sun_command

    return sun_command(args.hdri, args.json)


def _cmd_render(args) -> int:
    from ibl_dr.augment.augmenter import Augmenter
    from ibl_dr.core.display import to_display
    from ibl_dr.core.exr import write_exr
    from ibl_dr.core.io import json_safe, write_json_atomic, write_png

    scene, offline, when, frame = _frame_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with Augmenter(
        scene, offline, model=args.model, lookup=args.lookup, darkening=args.darkening,
        supersample=args.supersample, sun_samples=args.sun_samples,
    ) as aug:  # fmt: skip
        a = aug.frame(frame, when)
    write_exr(out / "augmented.exr", a.hdr)
    write_png(out / "augmented.png", to_display(a.hdr, exposure=args.exposure))
    e = a.result.estimate
    report = {
        "scene": scene.name,
        "frame": str(frame.path),
        "time_utc": a.result.time_utc.isoformat(),
        "Pa": e.Pa,
        "Pd": e.Pd,
        "sun_visible": e.sun_visible,
        "lookup": args.lookup,
        "darkening": args.darkening,
        "supersample": args.supersample,
        "sun_samples": args.sun_samples,
        "casters": a.casters,
        "ms": a.ms,
        "render_ms": a.layer.ms,
    }
    write_json_atomic(out / "render.json", json_safe(report))
    print(f"wrote {out / 'augmented.exr'}, {out / 'augmented.png'}, {out / 'render.json'}")
    print(f"Pa  {_format_rgb(e.Pa, e.Pa_sigma)}")
    print(f"Pd  {_format_rgb(e.Pd, e.Pd_sigma)}  (sun_visible {e.sun_visible})")
    return 0


def _cmd_evaluate(args) -> int:
    from ibl_dr.cli.evaluate import run_evaluate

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


def _cmd_study(args) -> int:
    from ibl_dr.cli.study import run_study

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


def _cmd_sequence(args) -> int:
    from ibl_dr.sequence.folder import generate

    seq = generate(
        args.scene, args.out, date=args.date, start=args.start, end=args.end,
        frames=args.frames, weather=args.weather, day=args.day, spp=args.spp,
        encoding="png" if args.png else "exr", workers=args.workers, scheduler=args.scheduler,
        progress=not args.quiet,
    )  # fmt: skip
    g = seq.meta["generator"]
    print(
        f"{len(seq)} frames ({seq.encoding}) → {args.out}; weather: {g['weather_site']} "
        f"({g['weather_file']}), day {g['weather_day_of_year']}"
    )
    return 0


def _cmd_replay(args) -> int:
    from ibl_dr.sequence.replay import replay

    rep = replay(
        args.scene, args.sequence, args.out, offline=args.offline, every=args.every,
        realtime=args.realtime, speed=args.speed, filter=not args.no_filter,
        video=not args.no_video, sun_threshold_deg=args.sun_threshold,
        max_frames=args.max_frames, show=args.show, progress=not args.quiet,
    )  # fmt: skip
    if args.json:
        print(json.dumps(rep, indent=1, allow_nan=False))
    else:
        err = rep["Pa_rel_error_median"]
        steady = "—" if rep["fps_steady"] is None else f"{rep['fps_steady']:.1f}"
        print(
            f"{rep['processed']} of {rep['frames']} frames in {rep['seconds']:.1f} s "
            f"({rep['fps']:.2f} fps; {steady} fps while the sun maps hold), "
            f"{len(rep['skipped'])} skipped, {rep['dropped']} dropped → {args.out}"
            + ("" if err is None else f"; Pa error median {100 * err:.1f} %")
            + (
                ""
                if rep["Pd_rel_error_median"] is None
                else f", Pd {100 * rep['Pd_rel_error_median']:.1f} %"
            )
        )
    return 130 if rep["interrupted"] else 0


def _cmd_demo(args) -> int:
    from ibl_dr.cli.demo import run_demo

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


def _cmd_bench(args) -> int:
    from ibl_dr.cli import bench

    t0 = time.perf_counter()
    figs = bench.run(quick=args.quick)
    if args.out:
        bench.write(figs, Path(args.out), quick=args.quick, seconds=time.perf_counter() - t0)
    if args.json:
        print(json.dumps([f.to_json() for f in figs], indent=1, allow_nan=False))
    else:
        print(bench.markdown(figs))
    return 0


def _add_frame_arguments(sp) -> None:
    """The arguments of a command on one camera frame (read by :func:`_frame_args`)."""
    sp.add_argument("scene")
    sp.add_argument("frame", help="camera frame: .exr, or 8-bit sRGB .png/.jpg/.jpeg")
    sp.add_argument(
        "--time",
        help="when the frame was taken, ISO 8601; without an offset, local clock time at the "
        "site (default: the scene's capture time, capture.time)",
    )
    sp.add_argument(
        "--offline", help="folder of `ibl-dr offline` (default results/offline/<scene>)"
    )
    sp.add_argument("--model", choices=("2term", "3term"), default="3term")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ibl-dr", description=__doc__.splitlines()[0])
    p.add_argument(
        "--variant",
        choices=backend.SUPPORTED_VARIANTS,
        help=f"Mitsuba variant (default: cuda_ad_rgb with a GPU, else llvm_ad_rgb; "
        f"also ${backend.VARIANT_ENV})",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True)

    sub.add_parser("env", help="show the back ends in use").set_defaults(func=_cmd_env)

    sp = sub.add_parser("info", help="validate a scene and summarise it")
    sp.add_argument("scene")
    sp.set_defaults(func=_cmd_info)

    sp = sub.add_parser("solar", help="sun position (NREL SPA) for a site and time")
    sp.add_argument("--lat", type=float, required=True, help="latitude, degrees north")
    sp.add_argument("--lon", type=float, required=True, help="longitude, degrees east")
    sp.add_argument("--timezone", default="UTC", help="IANA zone for times without an offset")
    sp.add_argument("--time", required=True, help="ISO 8601 time")
    sp.set_defaults(func=_cmd_solar)

    sp = sub.add_parser("offline", help="all offline maps of a scene (EXR, contact sheet, JSON)")
    sp.add_argument("scene")
    sp.add_argument("--out", help="output folder (default results/offline/<scene>)")
    grp = sp.add_mutually_exclusive_group()
    grp.add_argument("--quick", action="store_true", help="low sample counts (tests, CI)")
    grp.add_argument(
        "--profile", choices=("full", "pipeline", "quick"),
        help="full (default), pipeline (the maps as full, cheaper ground truths), quick",
    )  # fmt: skip
    sp.add_argument("--no-cache", action="store_true", help="recompute even if cached")
    sp.add_argument("--results", help="also write the albedo convergence curve here")
    sp.add_argument(
        "--compare-adam",
        action="store_true",
        help="also run prb + Adam inverse GI and report its error curve",
    )
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_offline)

    sp = sub.add_parser("sun", help="detect the sun in an HDR equirect capture")
    sp.add_argument("hdri")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=_cmd_sun)

    sp = sub.add_parser(
        "estimate",
        help="Pa and Pd (sky and sun irradiance, RGB) from one camera frame",
        description="Estimate Pa and Pd from one camera frame of SCENE, using the offline maps "
        "of `ibl-dr offline SCENE`. FRAME: .exr (linear radiance) or 8-bit sRGB .png/.jpg "
        "(decoded by the sRGB EOTF; pixels at code 255 in any channel are saturated and not "
        "used), the camera's resolution.",
    )
    _add_frame_arguments(sp)
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument(
        "--sky",
        choices=("shape", "uniform"),
        default="shape",
        help="sky weight c of the current sky shape or of the uniform dome (default shape)",
    )
    sp.add_argument("--samples", type=int, default=500, help="pixels per frame (default 500)")
    sp.add_argument("--seed", type=int, default=0, help="random seed of the pixel choice")
    sp.set_defaults(func=_cmd_estimate)

    sp = sub.add_parser(
        "render",
        help="augment one camera frame: estimate, relight, probes, real-time render, composite",
        description="Render SCENE's virtual objects into FRAME (the camera's resolution; .exr or "
        "8-bit sRGB .png/.jpg) with the lighting estimated from it, using the offline maps of "
        "`ibl-dr offline SCENE`; writes augmented.exr (linear HDR), augmented.png (display) and "
        "render.json to --out.",
    )
    _add_frame_arguments(sp)
    sp.add_argument("--out", required=True)
    sp.add_argument("--lookup", choices=("vertex", "pixel"), default="vertex")
    sp.add_argument("--darkening", choices=("normal", "paper"), default="normal")
    sp.add_argument(
        "--supersample",
        type=int,
        choices=(1, 2, 3, 4),
        default=1,
        help="samples per side of a pixel: antialiased edges (docs/RENDER.md)",
    )
    sp.add_argument("--sun-samples", type=int, default=1, metavar="K",
                    help="directions over the sun's disc for the objects' shadows (penumbrae; "
                    "default 1: hard shadows)")  # fmt: skip
    sp.add_argument("--exposure", type=float, help="display exposure (default: auto, log-average)")
    sp.set_defaults(func=_cmd_render)

    sp = sub.add_parser(
        "evaluate",
        help="the real-time augmented frames against path-traced references (ΔE2000, Pa/Pd)",
        description="For several lighting states of SCENE: a path-traced frame, its real-time "
        "augmentation, and a reference composite by differential rendering (Debevec 1998); "
        "ΔE2000 per region (object, shadow, edges, rest), Pa/Pd and probe-irradiance errors, "
        "real-time ms. Writes evaluate.json and images to --out (default "
        "results/evaluate/<scene>).",
    )
    sp.add_argument("scene")
    sp.add_argument("--out")
    sp.add_argument(
        "--offline", help="folder of `ibl-dr offline` (default results/offline/<scene>)"
    )
    sp.add_argument("--quick", action="store_true", help="two states, fewer reference samples")
    sp.add_argument("--json", action="store_true", help="print the report as JSON")
    sp.add_argument(
        "--supersample",
        type=int,
        default=1,
        choices=range(1, 5),
        metavar="1-4",
        help="render at N×N samples per pixel (antialiased edges; default 1)",
    )
    sp.add_argument(
        "--sun-samples",
        type=int,
        default=1,
        metavar="K",
        help="directions over the sun's disc for the objects' shadows (penumbrae; "
        "default 1: hard shadows)",
    )
    grp = sp.add_mutually_exclusive_group()
    grp.add_argument("--workers", type=int, help="path-trace the references on N local processes")
    grp.add_argument("--scheduler", help="path-trace the references on a Dask cluster")
    sp.set_defaults(func=_cmd_evaluate)

    sp = sub.add_parser(
        "sequence",
        help="generate a day's image sequence (sun model, real weather, Mitsuba frames)",
        description="Frames of SCENE from --start to --end local time on --date (default the "
        "capture's), the sun from the sun model, sun and sky scaled by the clearness of a TMY3 "
        "day (default pvlib's 703165TY.csv and its most variable summer day), path-traced by "
        "Mitsuba with 1 %% sensor noise; writes the folder format of docs/SEQUENCE.md.",
    )
    sp.add_argument("scene")
    sp.add_argument("--out", required=True)
    sp.add_argument("--date", help="YYYY-MM-DD (default the capture's date)")
    sp.add_argument("--start", default="09:00", help="local clock time of the first frame")
    sp.add_argument("--end", default="18:00", help="local clock time of the last frame")
    sp.add_argument("--frames", type=int, default=24)
    sp.add_argument("--weather", help="TMY3 file (default pvlib's 703165TY.csv)")
    sp.add_argument("--day", type=int, help="day of the year in the weather file")
    sp.add_argument("--spp", type=int, default=64, help="samples per pixel per frame")
    sp.add_argument("--png", action="store_true", help="8-bit sRGB frames (camera response)")
    grp = sp.add_mutually_exclusive_group()
    grp.add_argument("--workers", type=int, help="render on a local Dask cluster of N processes")
    grp.add_argument("--scheduler", help="render on an existing Dask cluster (tcp://HOST:PORT)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_sequence)

    sp = sub.add_parser(
        "replay",
        help="augment a sequence frame by frame: MP4, PNGs, per-frame CSV, summary",
        description="Per frame: estimate (temporally filtered), plan, per-sun maps when the sun "
        "moved, probes, render, composite. Writes replay.csv, replay.mp4, frames/*.png and "
        "replay.json to --out (docs/SEQUENCE.md).",
    )
    sp.add_argument("scene")
    sp.add_argument("sequence", help="a sequence folder (ibl-dr sequence)")
    sp.add_argument("--out", required=True)
    sp.add_argument(
        "--offline", help="folder of `ibl-dr offline` (default results/offline/<scene>)"
    )
    sp.add_argument("--every", type=int, default=10, help="write a PNG every N frames")
    sp.add_argument("--realtime", action="store_true", help="pace frames to their timestamps")
    sp.add_argument(
        "--speed", type=float, default=600.0,
        help="with --realtime: sequence seconds per wall-clock second",
    )  # fmt: skip
    sp.add_argument("--no-filter", action="store_true", help="no temporal filter on Pa, Pd")
    sp.add_argument("--no-video", action="store_true")
    sp.add_argument(
        "--sun-threshold", type=float, default=0.5,
        help="degrees the sun moves before the per-sun maps are rebuilt",
    )  # fmt: skip
    sp.add_argument("--max-frames", type=int)
    sp.add_argument("--show", action="store_true", help="a live window when a display exists")
    sp.add_argument("--json", action="store_true", help="print the summary as JSON")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_replay)

    sp = sub.add_parser(
        "demo",
        help="the whole system from nothing on the default scene, with an HTML report",
        description="Offline maps, a generated hour of frames (sun moving, a cloud passing), "
        "the replay, references for a few frames, and results/demo/report.html (ibl_dr.cli.demo).",
    )
    sp.add_argument("--out", default="results/demo")
    sp.add_argument("--scene", default="scenes/courtyard")
    sp.add_argument("--frames", type=int, help="frames in the sequence (default 30)")
    sp.add_argument("--spp", type=int, help="samples per pixel of the frames (default 32)")
    sp.add_argument("--start", help="local clock time HH:MM the sequence starts (default 14:05; "
                    "under a real captured sky 45 minutes before the capture)")  # fmt: skip
    sp.add_argument("--end", help="local clock time HH:MM it ends (default 14:50; under a real "
                    "captured sky the capture's time)")  # fmt: skip
    sp.add_argument("--workers", type=int, help="render the frames on N local Dask processes")
    sp.add_argument("--quiet", action="store_true", help="no progress bars")
    sp.set_defaults(func=_cmd_demo)

    sp = sub.add_parser(
        "study",
        help="accuracy against time for a matrix of configurations (CSV, Markdown, Pareto plot)",
        description="ΔE2000 against path-traced references and ms per frame for the "
        "configurations of ibl_dr.cli.study (ambient model, probe spacing and directions, lookup, "
        "estimate model, darkening, env-map resolution, path-traced spp) on the states of "
        "`ibl-dr evaluate`. Writes study.csv, study.md, pareto.png, study.json to --out "
        "(default results/study, or results/study/quick). --quick: the courtyard, two states, "
        "a subset (≤ 5 minutes here once the offline maps exist).",
    )
    sp.add_argument("--scene", action="append", help="a scene folder (repeatable; default both)")
    sp.add_argument("--out")
    sp.add_argument(
        "--offline-root", help="folder holding `ibl-dr offline` per scene (default results/offline)"
    )
    sp.add_argument("--quick", action="store_true")
    sp.add_argument("--json", action="store_true", help="print the summary as JSON")
    sp.set_defaults(func=_cmd_study)

    sp = sub.add_parser(
        "bench",
        help="per-stage timings (median of repeats) with side-by-side comparisons",
        description="Benchmarks on the embedded scenes (ibl_dr.cli.bench); --quick: the courtyard "
        "only, fewer repeats (≤ 2 minutes here).",
    )
    sp.add_argument("--json", action="store_true", help="print the figures as a JSON list")
    sp.add_argument("--quick", action="store_true")
    sp.add_argument("--out", help="also write bench.json and bench.md to this folder")
    sp.set_defaults(func=_cmd_bench)

    sp = sub.add_parser("preview", help="G-buffers, a path-traced view and a contact sheet")
    sp.add_argument("scene")
    sp.add_argument("--out", required=True)
    sp.add_argument("--spp", type=int, default=64, help="samples per pixel of the camera view")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_cmd_preview)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.variant:
        os.environ[backend.VARIANT_ENV] = args.variant
    try:
        return args.func(args)
    except (ValueError, OSError, backend.BackendError, KeyError) as exc:
        if args.debug:
            raise
        print(f"ibl-dr {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
