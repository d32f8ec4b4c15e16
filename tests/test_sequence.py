"""Sequences: real-weather clearness, the folder format and its checks, the 8-bit camera
response, and frames rendered on a Dask cluster equal to a serial run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ibl_dr.cli.demo import DEFAULTS, HDRI_WINDOW_MIN, sequence_window
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.weather import _solar_time, clearness, passing_cloud_day, scales_at
from ibl_dr.sequence.folder import TRUTH_COLUMNS, generate, read_sequence, srgb8

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- weather


def test_clearness_of_the_shipped_tmy_file():

    c = clearness("703165TY.csv")
    assert len(c.times) == 8760 and str(c.times.tz) == "UTC"
    ok = np.isfinite(c.kb)
    assert 1000 < ok.sum() < 5000  # hours with the clear-sky DNI above 300 W/m²
    assert np.all(c.kb[ok] >= 0) and np.all(c.kd[ok] > 0)
    # the normalisation: in the clear hours the measured beam is the clear-sky model's. The
    # model's Linke turbidity 3 is a generic clear sky; this site's clear hours are 2.6 %
    # hazier (median 0.974), and a wrong normalisation (W vs kW, hour-ending times) is ≥ 20 %
    k = c.kb[ok]
    assert np.median(k[k > 0.7]) == pytest.approx(1.0, abs=0.05)
    d = passing_cloud_day(c)
    assert 121 <= d <= 243
    # one calendar year: the file takes each month from another year (1991, 1996 — a leap
    # year —, 1999 …); read as they are, a day of the year would hold two calendar days

    doy, hours = _solar_time(c.times, c.longitude_deg)
    for day in range(2, 365):
        h = np.sort(hours[doy == day])
        # 24 hours (± one at a solar midnight the equation of time moves past a half hour)
        assert 23 <= len(h) <= 25 and np.all(np.diff(h) > 0.99), day


def test_scales_follow_solar_time_and_interpolate():

    c = clearness()
    doy, hours = _solar_time(c.times, c.longitude_deg)
    sel = np.flatnonzero((doy == 132) & np.isfinite(c.kb))
    i, j = sel[len(sel) // 2], sel[len(sel) // 2 + 1]
    # a frame at Aalborg (9.92° E) at the same apparent solar time as hour i gets hour i's
    # clearness exactly, and halfway to hour j the mean of the two
    import pvlib

    day = pd.Timestamp("2026-05-12", tz="UTC")  # day 132 of 2026
    eot_h = float(pvlib.solarposition.equation_of_time_spencer71(132)) / 60.0
    for h, want in ((hours[i], c.kb[i]), ((hours[i] + hours[j]) / 2, (c.kb[i] + c.kb[j]) / 2)):
        t = day + pd.Timedelta(hours=h - 9.921 / 15.0 - eot_h)
        kb, _ = scales_at(c, 132, pd.DatetimeIndex([t]), 9.921)
        assert kb[0] == pytest.approx(want, abs=1e-9)  # Timedelta rounds to 1 ns
    with pytest.raises(ValueError, match="time zone"):
        scales_at(c, 132, pd.DatetimeIndex([pd.Timestamp("2026-05-12 12:00")]), 9.921)
    with pytest.raises(FileNotFoundError, match="pvlib ships"):
        clearness("no_such_tmy.csv")


# --------------------------------------------------------------------------- format


def _folder(tmp_path, rows, *, meta=None, scene=None):
    """A sequence folder with ``rows`` ``(file, time_utc)`` (files not written)."""

    scene = scene or load_scene(ROOT / "scenes" / "parking")
    c = scene.camera
    d = tmp_path / "seq"
    d.mkdir()
    m = {"format": 1, "scene": scene.name, "encoding": "exr",
         "camera": {"resolution": list(c.resolution), "vfov_deg": c.vfov_deg,
                    "world_from_camera": np.asarray(c.world_from_camera).tolist()}}  # fmt: skip
    m.update(meta or {})
    (d / "sequence.json").write_text(json.dumps(m))
    lines = ["index,file,time_utc"] + [f"{k},{f},{t}" for k, (f, t) in enumerate(rows)]
    (d / "frames.csv").write_text("\n".join(lines) + "\n")
    return d, scene


def test_a_well_formed_folder_reads_back(tmp_path):
    d, scene = _folder(tmp_path, [("a.exr", "2026-06-21T10:00:00Z"),
                                  ("b.exr", "2026-06-21T12:00:01+02:00")])  # fmt: skip
    seq = read_sequence(d, scene=scene)
    assert len(seq) == 2 and seq.resolution == tuple(scene.camera.resolution)
    assert seq.frames[1].time == pd.Timestamp("2026-06-21T10:00:01Z")
    assert seq.frames[0].path == d / "a.exr" and seq.truth == {}


@pytest.mark.parametrize(
    ("rows", "meta", "match"),
    [
        ([("a.exr", "2026-06-21T10:00:00Z"), ("b.exr", "2026-06-21T09:59:59Z")], None,
         r"line 3: .*not after the previous frame"),
        ([("a.exr", "2026-06-21T10:00:00Z"), ("b.exr", "2026-06-21T10:00:00Z")], None,
         r"line 3: .*increasing time order"),
        ([("a.exr", "2026-06-21T10:00:00")], None, r"line 2: .*no time zone"),
        ([("a.exr", "")], None, r"line 2: time_utc is missing"),
        ([("a.exr", "tomorrow")], None, r"line 2: .*not an ISO 8601"),
        ([("a.exr", "2026-06-21T10:00:00Z")], {"format": 2}, r"sequence.json: format 2"),
        ([("a.exr", "2026-06-21T10:00:00Z")], {"encoding": "tiff"}, r"encoding"),
        ([("a.exr", "2026-06-21T10:00:00Z")], {"encoding": "png"}, r"exposure"),
        ([("a.exr", "2026-06-21T10:00:00Z")], {"camera": {"resolution": [320, 240]}},
         r"resolution \[320, 240\] differs"),
        ([], None, r"frames.csv: no frames"),
    ],
)  # fmt: skip
def test_bad_folders_name_the_file_and_line(tmp_path, rows, meta, match):

    d, scene = _folder(tmp_path, rows, meta=meta)
    with pytest.raises(ValueError, match=match):
        read_sequence(d, scene=scene)


def test_duplicate_indices_and_a_bad_truth_file_are_refused(tmp_path):

    d, _ = _folder(tmp_path, [("a.exr", "2026-06-21T10:00:00Z"), ("b.exr", "2026-06-21T10:01:00Z")])
    (d / "frames.csv").write_text(
        "index,file,time_utc\n0,a.exr,2026-06-21T10:00:00Z\n0,b.exr,2026-06-21T10:01:00Z\n"
    )
    with pytest.raises(ValueError, match="index 0 appears twice"):
        read_sequence(d)
    (d / "frames.csv").write_text("index,file,time_utc\n0,a.exr,2026-06-21T10:00:00Z\n")
    row = ["0", "2026-06-21T10:00:00Z"] + ["0.5"] * (len(TRUTH_COLUMNS) - 2)
    (d / "truth.csv").write_text(",".join(TRUTH_COLUMNS[:-1]) + "\n" + ",".join(row[:-1]) + "\n")
    with pytest.raises(ValueError, match=r"truth\.csv: missing columns \['Pd_b'\]"):
        read_sequence(d)
    row[5] = "cloudy"
    (d / "truth.csv").write_text(",".join(TRUTH_COLUMNS) + "\n" + ",".join(row) + "\n")
    with pytest.raises(ValueError, match=r"truth\.csv, line 2: .*cloudy"):
        read_sequence(d)
    row[5] = "nan"
    (d / "truth.csv").write_text(",".join(TRUTH_COLUMNS) + "\n" + ",".join(row) + "\n")
    with pytest.raises(ValueError, match=r"line 2: a value is not finite"):
        read_sequence(d)


def test_missing_files_are_named(tmp_path):

    with pytest.raises(FileNotFoundError, match=r"sequence\.json: missing"):
        read_sequence(tmp_path)
    d, _ = _folder(tmp_path, [("a.exr", "2026-06-21T10:00:00Z")])
    (d / "frames.csv").unlink()
    with pytest.raises(FileNotFoundError, match=r"frames\.csv: missing"):
        read_sequence(d)


def test_srgb_camera_response_round_trips_within_a_code_value():
    import colour

    L = np.geomspace(1e-3, 3.0, 300).reshape(10, 10, 3)
    v = srgb8(L, exposure=0.5)
    back = colour.cctf_decoding(v / 255.0, function="sRGB")
    lin = 0.5 * L
    under = lin < 1
    # decoding recovers k·L to half a code step of the sRGB curve; clipped values read 1
    step = colour.cctf_decoding(np.minimum(v / 255.0 + 0.5 / 255, 1), function="sRGB") - back
    assert np.all(np.abs(back - lin)[under] <= step[under] + 1e-6)
    assert np.all(back[~under] == 1.0)


# --------------------------------------------------------------------------- generating


def _start_dask_cluster(tmp: Path, workers: int) -> tuple[str, list]:
    """A ``dask scheduler`` and ``workers`` ``dask worker`` processes on 127.0.0.1 (ports
    chosen by the OS), as a user starts them; returns ``(address, processes)``."""
    import subprocess
    import sys
    import time

    bin_dir = Path(sys.executable).parent
    sf = tmp / "scheduler.json"
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
    procs = [subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)],
                              **quiet)]  # fmt: skip
    deadline, address = time.monotonic() + 60, None
    while address is None and time.monotonic() < deadline:
        try:  # written once the scheduler listens (read again if caught mid-write)
            address = json.loads(sf.read_text())["address"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.1)
    if address is None:
        procs[0].kill()
        pytest.fail("dask scheduler did not start in 60 s")
    for _ in range(workers):
        procs.append(subprocess.Popen([str(bin_dir / "dask"), "worker", "--scheduler-file",
                                       str(sf), "--nthreads", "1", "--no-dashboard",
                                       "--host", "127.0.0.1"], **quiet))  # fmt: skip
    return address, procs


def _wait_for_workers(address: str, n: int) -> None:
    from distributed import Client

    with Client(address, timeout=60) as c:
        c.wait_for_workers(n, timeout=60)


@pytest.mark.mitsuba
@pytest.mark.slow
def test_frames_on_a_dask_cluster_equal_a_serial_run(tmp_path):
    """Serial, a ``LocalCluster`` of two processes, and an existing cluster (``dask scheduler``
    and two ``dask worker`` processes, reached by ``ibl-dr sequence --scheduler``): the same
    bytes in every frame and the same truth."""
    import subprocess
    import sys

    kw = dict(frames=2, start="12:00", end="12:01", spp=2, progress=False)
    scene = ROOT / "scenes" / "parking"
    a = generate(scene, tmp_path / "serial", **kw)
    b = generate(scene, tmp_path / "dask", workers=2, **kw)
    address, procs = _start_dask_cluster(tmp_path, 2)
    try:
        _wait_for_workers(address, 2)
        cmd = [sys.executable, "-m", "ibl_dr.cli.main", "sequence", str(scene),
               "--out", str(tmp_path / "cluster"), "--frames", "2", "--start", "12:00",
               "--end", "12:01", "--spp", "2", "--scheduler", address, "--quiet"]  # fmt: skip
        run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    c = read_sequence(tmp_path / "cluster")
    for other in (b, c):
        for fa, fb in zip(a.frames, other.frames, strict=True):
            assert fa.path.read_bytes() == fb.path.read_bytes()
        assert (a.root / "truth.csv").read_text() == (other.root / "truth.csv").read_text()
        assert a.meta == other.meta
    t = a.truth[1]
    assert float(t["sun_scale"]) >= 0 and float(t["Pa_g"]) > 0
    assert not list(tmp_path.rglob("*.tmp"))


def test_demo_window_under_a_real_sky_ends_at_the_capture():

    plaza, courtyard = (
        load_scene(ROOT / "scenes" / "plaza"),
        load_scene(ROOT / "scenes" / "courtyard"),
    )
    assert plaza.capture.truth["sky"] == "hdri" and HDRI_WINDOW_MIN == 45
    assert sequence_window(plaza) == ("16:24", "17:09")  # captured 17:09 CET
    assert sequence_window(courtyard) == (DEFAULTS["start"], DEFAULTS["end"])
    assert sequence_window(plaza, "10:00", "11:00") == ("10:00", "11:00")
