"""The demo's HTML report, loaded in headless Chromium: it renders, every image decodes, and
the screenshot is not blank."""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from ibl_dr.core.io import write_png
from ibl_dr.sequence.replay import _RowWriter
from ibl_dr.sequence.report import write_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _replay_dir(root):
    """A replay folder as :func:`ibl_dr.sequence.replay.replay` leaves it (10 frames, two
    evaluated)."""
    import pandas as pd

    d = root / "replay"
    (d / "frames").mkdir(parents=True)
    rng = np.random.default_rng(0)
    w = _RowWriter(d / "replay.csv")
    t0 = pd.Timestamp("2026-06-21T12:00:00Z")
    for k in range(10):
        row = {"index": k, "time_utc": (t0 + pd.Timedelta(minutes=k)).isoformat(),
               "status": "ok", "sun_visible": k > 3, "sun_maps_rebuilt": k % 3 == 0,
               "Pa_rel_error": 0.01 * (k % 3), "Pd_rel_error": 0.02 if k > 3 else None}  # fmt: skip
        for q, v in (("Pa", 0.8), ("Pd", 0.2 + 0.1 * k)):
            for c in "rgb":
                row[f"{q}_{c}"] = v * (1 + 0.01 * rng.standard_normal())
                row[f"{q}_true_{c}"] = v
                row[f"{q}_sigma_{c}"] = 0.01 * v
        w.write(row)
        if k % 5 == 0:
            write_png(d / "frames" / f"{k:06d}.png", rng.integers(0, 255, (48, 64, 3), np.uint8))
    w.close()
    ev = []
    for k in (2, 7):
        e = d / "eval" / f"{k:06d}"
        e.mkdir(parents=True)
        for n in ("augmented", "reference", "delta_e"):
            write_png(e / f"{n}.png", rng.integers(0, 255, (48, 64, 3), np.uint8))
        ev.append({"index": k, "time_utc": (t0 + pd.Timedelta(minutes=k)).isoformat(),
                   "sun_scale": 0.5, "object_delta_e2000": 1.5, "shadow_delta_e2000": None,
                   "reference_spp": 256,
                   "images": {n: f"eval/{k:06d}/{n}.png" for n in ("augmented", "reference",
                                                                   "delta_e")}})  # fmt: skip
    summary = {"processed": 10, "skipped": [], "dropped": 0, "fps": 2.0, "fps_steady": 20.0,
               "sun_map_rebuilds": {"sharp": 4, "smooth": 1}, "Pa_rel_error_median": 0.01,
               "Pa_rel_error_p95": 0.02, "Pd_rel_error_median": 0.02, "Pd_rel_error_p95": 0.03,
               "Pa_raw_rel_error_median": 0.015, "Pd_raw_rel_error_median": 0.025,
               "cloud_frames": {"truth_cloudy": 4, "flagged": 4, "agree": 10, "frames": 10,
                                "flagged_true_sun_scale_max": 0.1,
                                "visible_true_sun_scale_min": 0.4},
               "ms_median": {"estimate": 1.0, "render": 30.0}, "evaluation": ev}  # fmt: skip
    return d, summary


def _write(tmp_path):

    d, summary = _replay_dir(tmp_path)
    f = write_report(tmp_path, replay_dir=d, summary=summary,
                     timings={"sequence": 60.0, "replay": 20.0},
                     meta={"scene": "courtyard", "machine": "test", "command": "ibl-dr demo",
                           "sequence": "10 frames"})  # fmt: skip
    return f


def test_report_refers_only_to_files_that_exist(tmp_path):
    f = _write(tmp_path)
    html = f.read_text()
    srcs = re.findall(r"<img src='([^']+)'", html)
    assert len(srcs) == 2 + 2 * 3 + 2  # two plots, two evaluated frames, two replayed frames
    for s in srcs:
        assert (f.parent / s).is_file(), s
    assert "1.00 %" in html and "0.10 / 0.40" in html
    assert not list(tmp_path.rglob("*.tmp"))


def test_report_renders_in_headless_chromium(tmp_path):
    import imageio.v3 as iio

    if CHROMIUM is None:
        # scripts/setup.sh installs it; under CI (CI=true) its absence is a failure, not a skip
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: scripts/setup.sh should have installed it")
        pytest.skip("chromium not installed (scripts/setup.sh installs it, as root)")

    f = _write(tmp_path)
    n_img = len(re.findall(r"<img ", f.read_text()))
    args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            "--virtual-time-budget=5000", f"--user-data-dir={tmp_path / 'profile'}"]  # fmt: skip
    dom = subprocess.run([*args, "--dump-dom", f.as_uri()], capture_output=True, text=True,
                         timeout=120, check=True).stdout  # fmt: skip
    m = re.search(r'data-images="(\d+)/(\d+)"', dom)
    assert m, "the page's load handler did not run"
    assert int(m.group(1)) == int(m.group(2)) == n_img  # every image decoded
    shot = tmp_path / "shot.png"
    subprocess.run([*args, "--window-size=1200,1600", f"--screenshot={shot}", f.as_uri()],
                   capture_output=True, timeout=120, check=True)  # fmt: skip
    img = iio.imread(shot)[..., :3].astype(float)
    assert img.shape[:2] == (1600, 1200)
    # not blank: text, tables and plots make dark pixels and structure on the white page
    assert (img.mean(axis=-1) < 128).mean() > 0.01 and img.std() > 20
