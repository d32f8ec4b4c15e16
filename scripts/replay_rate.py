"""Replay at a live frame rate: a sequence's frames re-timed ``--dt`` seconds apart (cycled to
``--frames``), replayed, with the process's resident memory sampled every frame.

    python scripts/replay_rate.py results/demo/sequence --frames 2000 --dt 1.0

The figures the README quotes (fps over the run and between sun-map rebuilds, median ms per
stage, RSS at the rebuilds) are printed as JSON. A live camera at 1 fps moves the sun ~0.004°
per frame, so the per-sun maps are rebuilt every ~2 minutes of footage, not every frame as in a
time-lapse.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import pandas as pd

from ibl_dr.augment.augmenter import AugmentOptions
from ibl_dr.sequence.folder import read_sequence
from ibl_dr.sequence.replay import ReplayOptions, replay


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence", help="a sequence folder (e.g. results/demo/sequence)")
    ap.add_argument("--scene", default="scenes/courtyard")
    ap.add_argument("--offline", help="offline maps (default results/offline/<scene>)")
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--dt", type=float, default=1.0, help="seconds between frames")
    ap.add_argument("--wait", action="store_true",
                    help="frames wait for the per-sun maps made ahead (default: as a live camera, "
                         "they keep the last maps until the new ones are ready)")  # fmt: skip
    a = ap.parse_args()
    src = read_sequence(a.sequence)
    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "seq"
        seq.mkdir()
        shutil.copy(src.root / "sequence.json", seq / "sequence.json")
        t0 = src.frames[0].time
        rows = ["index,file,time_utc"]
        for k in range(a.frames):
            t = (t0 + pd.Timedelta(seconds=k * a.dt)).isoformat()
            rows.append(f"{k},{src.frames[k % len(src)].path.resolve()},{t}")
        (seq / "frames.csv").write_text("\n".join(rows) + "\n")
        rss = []

        def on_frame(row):
            rebuilt = row["sun_maps_rebuilt"] or row.get("smooth_maps_rebuilt")
            rss.append((int(row["index"]), round(_rss_mib()), bool(rebuilt)))

        live = ReplayOptions(every=10**9, augment=AugmentOptions(wait_for_maps=not a.wait))
        rep = replay(a.scene, seq, Path(tmp) / "out", live,
                     offline=a.offline, progress=True, on_frame=on_frame)  # fmt: skip
    steady = [r for r in rss if not r[2]]
    half = [m for k, m, _ in steady if k >= a.frames // 4]
    print(json.dumps({
        "frames": a.frames, "dt_s": a.dt, "fps": rep["fps"], "fps_steady": rep["fps_steady"],
        "frame_ms_max_after_first": rep["frame_ms_max_after_first"],
        "frames_over_150_ms": rep["frames_over_slow_ms"],
        "slowest_frames": rep["slowest_frames"],
        "rebuilds": rep["sun_map_rebuilds"], "ms_median": rep["ms_median"],
        "rss_mib_first": rss[0][1] if rss else None,
        "rss_mib_range_after_first_quarter": [min(half), max(half)] if half else None,
        "rss_mib_last": rss[-1][1] if rss else None, "machine": rep["machine"],
    }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
