"""``ibl-dr render SCENE FRAME --out DIR``: one camera frame augmented (estimate, relight, probes,
real-time render, differential composite; Debevec 1998, Jensen et al. 2006); writes
``augmented.exr`` (linear HDR), ``augmented.png`` (display) and ``render.json``."""

from __future__ import annotations

from pathlib import Path

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.cli.estimate import format_rgb, frame_args
from ibl_dr.core.display import to_display
from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import json_safe, write_json_atomic, write_png


def command(args) -> int:
    """``ibl-dr render``: augment the frame and write the images and ``render.json``."""
    scene, offline, when, frame = frame_args(args)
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
    print(f"Pa  {format_rgb(e.Pa, e.Pa_sigma)}")
    print(f"Pd  {format_rgb(e.Pd, e.Pd_sigma)}  (sun_visible {e.sun_visible})")
    return 0
