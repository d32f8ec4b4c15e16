"""``ibl-dr sequence SCENE --out SEQ``: a day's image sequence of a scene (the sun model, the
clearness of a real TMY3 day, frames path-traced by Mitsuba) in the folder format of
docs/SEQUENCE.md (:func:`ibl_dr.sequence.folder.generate`)."""

from __future__ import annotations

from ibl_dr.sequence.folder import generate


def command(args) -> int:
    """``ibl-dr sequence``: generate the frames and print one summary line."""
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
