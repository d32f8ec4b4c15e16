"""``ibl-dr estimate SCENE FRAME``: ``Pa``, ``Pd`` (sky and sun irradiance, linear RGB) of one
camera frame from the offline maps (Jensen, Andersen & Madsen 2006), printed or as JSON; and the
reading of a one-frame command's arguments, shared with ``ibl-dr render``."""

from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path

from ibl_dr.core.io import json_safe
from ibl_dr.core.paths import default_offline_dir
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.perframe.frame_io import Frame, read_frame
from ibl_dr.scene.spec import Scene, load_scene
from ibl_dr.scene.sun import parse_time


def format_rgb(x, sigma) -> str:
    """``R 0.1234 ± 0.0012  G …  B …`` (an undetermined sigma prints as ``inf``)."""
    return "  ".join(f"{ch} {v:.5g} ± {s:.2g}" for ch, v, s in zip("RGB", x, sigma, strict=True))


def frame_args(args) -> tuple[Scene, Path, datetime, Frame]:
    """``(scene, offline folder, time, frame)`` of a command on one camera frame (``scene``,
    ``frame``, ``--offline``, ``--time``); the frame must have the camera's size."""
    scene = load_scene(args.scene)
    offline = Path(args.offline) if args.offline else default_offline_dir(scene.name)
    when = parse_time(args.time, scene.site) if args.time is not None else scene.capture.time
    w, h = scene.camera.resolution
    return scene, offline, when, read_frame(args.frame, expect_hw=(h, w))


def command(args) -> int:
    """``ibl-dr estimate``: the estimate of one frame, as text or (``--json``) one JSON object."""
    scene, offline, when, frame = frame_args(args)
    fe = FrameEstimator(
        scene, offline, n_samples=args.samples, model=args.model, sky=args.sky, seed=args.seed
    )
    r = fe.estimate(frame, when)
    if args.json:
        out = r.to_json()
        out.update(frame=str(frame.path), frame_source=frame.source, scene=scene.name)
        out["offline"] = str(offline)
        print(json.dumps(json_safe(out), indent=2, allow_nan=False))
        return 0
    e, sun = r.estimate, r.sun
    where = "above" if sun.above_horizon else "below"
    print(f"scene {scene.name}, frame {frame.path} ({frame.source}), time {r.time_utc.isoformat()}")
    print(
        f"sun: elevation {sun.elevation_deg:.3f}°, azimuth {sun.azimuth_deg:.3f}° "
        f"({where} the horizon)"
    )
    print(f"model {e.model}, sky weight {r.sky}, {len(r.rows)} samples, {e.n_used} used")
    print(f"Pa  {format_rgb(e.Pa, e.Pa_sigma)}")
    print(f"Pd  {format_rgb(e.Pd, e.Pd_sigma)}")
    print(f"sun_visible {e.sun_visible}")
    print(f"condition number {e.condition_number:.3g}")
    print(f"outlier fraction {e.outlier_fraction:.3f}")
    print(f"reason: {e.reason}")
    return 0
