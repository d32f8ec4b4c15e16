"""``ibl-dr`` command line.

    ibl-dr [--variant V] [--debug] COMMAND ...

Commands: ``init DIR`` (a scene folder from your own capture and model), ``env`` (back ends in
use), ``info SCENE`` (validate a scene and summarise it),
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
import importlib
import logging
import os
import sys

from ibl_dr.core import backend
from ibl_dr.core.paths import default_offline_dir, default_output_dir

log = logging.getLogger("ibl_dr")

#: Each subcommand's handler, ``"module:function"``: a function of the parsed arguments that
#: returns the exit status. A handler's module is imported only when its command runs (the
#: command modules load Mitsuba, OpenGL, numba, pandas), so ``ibl-dr --help`` loads none of them.
COMMANDS = {
    "init": "ibl_dr.cli.init:command",
    "env": "ibl_dr.cli.env:command",
    "info": "ibl_dr.cli.info:info",
    "solar": "ibl_dr.cli.info:solar",
    "offline": "ibl_dr.cli.offline:command",
    "sun": "ibl_dr.cli.info:sun",
    "estimate": "ibl_dr.cli.estimate:command",
    "render": "ibl_dr.cli.render:command",
    "evaluate": "ibl_dr.cli.evaluate:command",
    "sequence": "ibl_dr.cli.sequence:command",
    "replay": "ibl_dr.cli.replay:command",
    "demo": "ibl_dr.cli.demo:command",
    "study": "ibl_dr.cli.study:command",
    "bench": "ibl_dr.cli.bench:command",
    "preview": "ibl_dr.cli.preview:command",
}

_OFFLINE_HELP = f"folder of `ibl-dr offline` (default {default_offline_dir('<scene>')})"
_SUN_SAMPLES_HELP = (
    "directions over the sun's disc for the objects' shadows (penumbrae; default 1: hard shadows)"
)


def run_command(args: argparse.Namespace) -> int:
    """Import the handler of ``args.command`` (:data:`COMMANDS`) and run it."""
    module, _, name = COMMANDS[args.command].partition(":")
    return getattr(importlib.import_module(module), name)(args)


# --------------------------------------------------------------------------- shared arguments


def _add_frame_arguments(sp) -> None:
    """The arguments of a command on one camera frame (read by
    :func:`ibl_dr.cli.estimate.frame_args`)."""
    sp.add_argument("scene")
    sp.add_argument("frame", help="camera frame: .exr, or 8-bit sRGB .png/.jpg/.jpeg")
    sp.add_argument(
        "--time",
        help="when the frame was taken, ISO 8601; without an offset, local clock time at the "
        "site (default: the scene's capture time, capture.time)",
    )
    sp.add_argument("--offline", help=_OFFLINE_HELP)
    sp.add_argument("--model", choices=("2term", "3term"), default="3term")


def _add_sun_samples(sp) -> None:
    sp.add_argument("--sun-samples", type=int, default=1, metavar="K", help=_SUN_SAMPLES_HELP)


def _add_cluster(sp, *, workers: str, scheduler: str) -> None:
    """``--workers N`` or ``--scheduler ADDRESS`` (a local or an existing Dask cluster)."""
    grp = sp.add_mutually_exclusive_group()
    grp.add_argument("--workers", type=int, help=workers)
    grp.add_argument("--scheduler", help=scheduler)


def _add_quiet(sp, help: str = "no progress bar") -> None:
    sp.add_argument("--quiet", action="store_true", help=help)


# --------------------------------------------------------------------------- subcommands


def _add_init(sub) -> None:
    sp = sub.add_parser(
        "init", help="a scene folder from your own HDRI capture and model (docs/OWN_DATA.md)"
    )
    sp.add_argument("dir", help="the new scene folder (must not exist, or be empty)")
    sp.add_argument("--capture", required=True, metavar="HDRI",
                    help="equirect HDR capture, 2:1: OpenEXR (any part/layer with R, G, B) or "
                    "Radiance .hdr")  # fmt: skip
    sp.add_argument("--model", required=True, action="append", metavar="MESH",
                    help="the real scene's model (GLB/GLTF/OBJ/PLY/STL, metres, +Y up); "
                    "repeat for several; one surface per part")  # fmt: skip
    sp.add_argument("--site", required=True, metavar="LAT,LON", help="degrees north, east")
    sp.add_argument("--time", required=True, help="capture time, ISO 8601 (no offset: local)")
    sp.add_argument("--timezone", default="UTC", help="IANA zone of the site (default UTC)")
    sp.add_argument("--object", action="append", metavar="MESH", help="a virtual object")
    sp.add_argument("--north", metavar="DEG|sun",
                    help="azimuth of the capture's column u = 0, clockwise from north, or "
                    "'sun' (default: 'sun' when the capture shows one, else 0)")  # fmt: skip
    sp.add_argument(
        "--position",
        metavar="X,Y,Z",
        help="capture point, m (default: the model's plan centre, 1.5 m up)",
    )
    sp.add_argument("--resolution", metavar="WxH",
                    help="working size (default 512x256, or the file's when smaller)")  # fmt: skip
    sp.add_argument(
        "--description",
        default="",
        help="free text for scene.toml (default: the files it was made from)",
    )
    sp.add_argument("--json", action="store_true", help="print one JSON object")


def _add_inspection(sub) -> None:
    sub.add_parser("env", help="show the back ends in use")
    sub.add_parser("info", help="validate a scene and summarise it").add_argument("scene")
    sp = sub.add_parser("solar", help="sun position (NREL SPA) for a site and time")
    sp.add_argument("--lat", type=float, required=True, help="latitude, degrees north")
    sp.add_argument("--lon", type=float, required=True, help="longitude, degrees east")
    sp.add_argument("--timezone", default="UTC", help="IANA zone for times without an offset")
    sp.add_argument("--time", required=True, help="ISO 8601 time")


def _add_offline(sub) -> None:
    sp = sub.add_parser("offline", help="all offline maps of a scene (EXR, contact sheet, JSON)")
    sp.add_argument("scene")
    sp.add_argument("--out", help=f"output folder (default {default_offline_dir('<scene>')})")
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
    _add_quiet(sp)


def _add_sun(sub) -> None:
    sp = sub.add_parser("sun", help="detect the sun in an HDR equirect capture")
    sp.add_argument("hdri")
    sp.add_argument("--json", action="store_true")


def _add_estimate(sub) -> None:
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


def _add_render(sub) -> None:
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
    _add_sun_samples(sp)
    sp.add_argument("--exposure", type=float, help="display exposure (default: auto, log-average)")


def _add_evaluate(sub) -> None:
    sp = sub.add_parser(
        "evaluate",
        help="the real-time augmented frames against path-traced references (ΔE2000, Pa/Pd)",
        description="For several lighting states of SCENE: a path-traced frame, its real-time "
        "augmentation, and a reference composite by differential rendering (Debevec 1998); "
        "ΔE2000 per region (object, shadow, edges, rest), Pa/Pd and probe-irradiance errors, "
        "real-time ms. Writes evaluate.json and images to --out (default "
        f"{default_output_dir('evaluate', '<scene>')}).",
    )
    sp.add_argument("scene")
    sp.add_argument("--out")
    sp.add_argument("--offline", help=_OFFLINE_HELP)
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
    _add_sun_samples(sp)
    _add_cluster(
        sp,
        workers="path-trace the references on N local processes",
        scheduler="path-trace the references on a Dask cluster",
    )


def _add_sequence(sub) -> None:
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
    _add_cluster(
        sp,
        workers="render on a local Dask cluster of N processes",
        scheduler="render on an existing Dask cluster (tcp://HOST:PORT)",
    )
    _add_quiet(sp)


def _add_replay(sub) -> None:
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
    sp.add_argument("--offline", help=_OFFLINE_HELP)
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
    _add_quiet(sp)


def _add_demo(sub) -> None:
    sp = sub.add_parser(
        "demo",
        help="the whole system from nothing on the default scene, with an HTML report",
        description="Offline maps, a generated hour of frames (sun moving, a cloud passing), "
        f"the replay, references for a few frames, and {default_output_dir('demo')}/report.html "
        "(ibl_dr.cli.demo).",
    )
    sp.add_argument("--out", default=str(default_output_dir("demo")))
    sp.add_argument("--scene", default="scenes/courtyard")
    sp.add_argument("--frames", type=int, help="frames in the sequence (default 30)")
    sp.add_argument("--spp", type=int, help="samples per pixel of the frames (default 32)")
    sp.add_argument("--start", help="local clock time HH:MM the sequence starts (default 14:05; "
                    "under a real captured sky 45 minutes before the capture)")  # fmt: skip
    sp.add_argument("--end", help="local clock time HH:MM it ends (default 14:50; under a real "
                    "captured sky the capture's time)")  # fmt: skip
    sp.add_argument("--workers", type=int, help="render the frames on N local Dask processes")
    _add_quiet(sp, "no progress bars")


def _add_study(sub) -> None:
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
        "--offline-root",
        help=f"folder holding `ibl-dr offline` per scene (default {default_output_dir('offline')})",
    )
    sp.add_argument("--quick", action="store_true")
    sp.add_argument("--json", action="store_true", help="print the summary as JSON")


def _add_bench(sub) -> None:
    sp = sub.add_parser(
        "bench",
        help="per-stage timings (median of repeats) with side-by-side comparisons",
        description="Benchmarks on the embedded scenes (ibl_dr.cli.bench); --quick: the courtyard "
        "only, fewer repeats (≤ 2 minutes here).",
    )
    sp.add_argument("--json", action="store_true", help="print the figures as a JSON list")
    sp.add_argument("--quick", action="store_true")
    sp.add_argument("--out", help="also write bench.json and bench.md to this folder")


def _add_preview(sub) -> None:
    sp = sub.add_parser("preview", help="G-buffers, a path-traced view and a contact sheet")
    sp.add_argument("scene")
    sp.add_argument("--out", required=True)
    sp.add_argument("--spp", type=int, default=64, help="samples per pixel of the camera view")
    _add_quiet(sp)


def build_parser() -> argparse.ArgumentParser:
    """The ``ibl-dr`` parser: the global options, then one subparser per command (in the order
    of ``ibl-dr --help``)."""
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
    for add in (_add_init, _add_inspection, _add_offline, _add_sun, _add_estimate, _add_render,
                _add_evaluate, _add_sequence, _add_replay, _add_demo, _add_study, _add_bench,
                _add_preview):  # fmt: skip
        add(sub)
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
        return run_command(args)
    except (ValueError, OSError, backend.BackendError, KeyError) as exc:
        if args.debug:
            raise
        print(f"ibl-dr {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
