"""``ibl-dr replay SCENE SEQ --out DIR``: a sequence augmented frame by frame as the live system
would run it (:func:`ibl_dr.sequence.replay.replay`; Jensen et al. 2006's per-frame loop); exit
status 130 when interrupted."""

from __future__ import annotations

import json

from ibl_dr.augment.augmenter import AugmentOptions
from ibl_dr.sequence.replay import ReplayOptions, replay


def command(args) -> int:
    """``ibl-dr replay``: run the replay; print its summary (one line, or ``--json``)."""
    options = ReplayOptions(
        every=args.every, realtime=args.realtime, speed=args.speed, filter=not args.no_filter,
        video=not args.no_video, max_frames=args.max_frames, show=args.show,
        augment=AugmentOptions(sun_threshold_deg=args.sun_threshold,
                               wait_for_maps=not args.realtime),  # live: never wait for maps
    )  # fmt: skip
    rep = replay(args.scene, args.sequence, args.out, options, offline=args.offline,
                 progress=not args.quiet)  # fmt: skip
    if args.json:
        print(json.dumps(rep, indent=1, allow_nan=False))
    else:
        print(_summary_line(rep, args.out))
    return 130 if rep["interrupted"] else 0


def _summary_line(rep: dict, out) -> str:
    """Frames processed, fps, skipped and dropped frames, the median errors of ``Pa``, ``Pd``."""
    err = rep["Pa_rel_error_median"]
    steady = "—" if rep["fps_steady"] is None else f"{rep['fps_steady']:.1f}"
    return (
        f"{rep['processed']} of {rep['frames']} frames in {rep['seconds']:.1f} s "
        f"({rep['fps']:.2f} fps; {steady} fps while the sun maps hold), "
        f"{len(rep['skipped'])} skipped, {rep['dropped']} dropped → {out}"
        + ("" if err is None else f"; Pa error median {100 * err:.1f} %")
        + (
            ""
            if rep["Pd_rel_error_median"] is None
            else f", Pd {100 * rep['Pd_rel_error_median']:.1f} %"
        )
    )
