"""Replay: outputs per frame, bad frames skipped without losing anything, pacing, interrupted
runs that leave valid files, and flat memory over long sequences."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.core.exr import write_exr
from ibl_dr.sequence.folder import generate, read_sequence
from ibl_dr.sequence.replay import CSV_COLUMNS, ReplayOptions, _StopOnSigint, replay

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.gl, pytest.mark.mitsuba]


@pytest.fixture(scope="module")
def parking_sequence(tmp_path_factory) -> Path:
    """Three frames of the parking scene two minutes apart (4 spp: cheap, noisy)."""

    out = tmp_path_factory.mktemp("seq") / "parking"
    generate(ROOT / "scenes" / "parking", out, frames=3, start="12:00", end="12:04", spp=4,
             progress=False)  # fmt: skip
    return out


@pytest.fixture(scope="module")
def parking_augmenter(offline_quick_parking):
    """One :class:`Augmenter` of the parking scene for the in-process replays (its per-sun
    maps made once, as in a session that replays several sequences)."""
    from ibl_dr.augment.augmenter import Augmenter
    from ibl_dr.scene.spec import load_scene

    with Augmenter(load_scene(ROOT / "scenes" / "parking"), offline_quick_parking) as aug:
        yield aug


def _long_copy(src: Path, dst: Path, n: int, *, dt_s: float = 1.0) -> Path:
    """A sequence of ``n`` frames that reuses ``src``'s frame files in turn, ``dt_s`` apart
    (the sun barely moves: each frame costs what a live frame costs)."""
    import pandas as pd

    seq = read_sequence(src)
    dst.mkdir(parents=True)
    shutil.copy(src / "sequence.json", dst / "sequence.json")
    t0 = seq.frames[0].time
    lines = ["index,file,time_utc"]
    for k in range(n):
        f = seq.frames[k % len(seq)].path
        t = (t0 + pd.Timedelta(seconds=k * dt_s)).isoformat()
        lines.append(f"{k},{f},{t}")
    (dst / "frames.csv").write_text("\n".join(lines) + "\n")
    return dst


def _rows(path: Path) -> list[dict]:

    with open(path, newline="") as f:
        rd = csv.DictReader(f)
        assert rd.fieldnames == CSV_COLUMNS
        rows = list(rd)
    for r in rows:  # every row complete: no torn line
        assert None not in r and all(v is not None for v in r.values())
    return rows


def _video_frames(path: Path) -> int:
    import imageio_ffmpeg

    n, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    return n


def test_replay_writes_every_output_and_skips_bad_frames(
    parking_sequence, offline_quick_parking, tmp_path
):  # a fresh Augmenter: the rows say which maps the first frames rebuilt
    import pandas as pd

    seq = tmp_path / "seq"
    shutil.copytree(parking_sequence, seq)
    # frame 1 unreadable (truncated), frame 3 (added) of the wrong size
    f1 = seq / "frames" / "000001.exr"
    f1.write_bytes(f1.read_bytes()[:2000])
    write_exr(seq / "frames" / "small.exr", np.full((240, 320, 3), 0.1, np.float32))
    last = (seq / "frames.csv").read_text().strip().splitlines()[-1].split(",")[2]
    later = (pd.Timestamp(last) + pd.Timedelta(minutes=1)).strftime("%Y-%m-%dT%H:%M:%SZ")
    with open(seq / "frames.csv", "a") as f:
        f.write(f"3,frames/small.exr,{later}\n")
    out = tmp_path / "out"
    seen = []
    rep = replay(ROOT / "scenes" / "parking", seq, out, ReplayOptions(every=1),
                 offline=offline_quick_parking, progress=False, on_frame=seen.append)  # fmt: skip
    rows = _rows(out / "replay.csv")
    assert [r["status"][:7] for r in rows] == ["ok", "skipped", "ok", "skipped"]
    assert "000001.exr" in rows[1]["status"] and "640×480" in rows[3]["status"]
    assert [s["index"] for s in rep["skipped"]] == [1, 3] and rep["processed"] == 2
    assert [r["index"] for r in seen] == [0, 2]
    assert json.loads((out / "replay.json").read_text()) == rep
    assert _video_frames(out / "replay.mp4") == 2 == rep["video_frames"]
    assert sorted(p.name for p in (out / "frames").glob("*.png")) == ["000000.png", "000002.png"]
    ok = [r for r in rows if r["status"] == "ok"]
    truth = {int(r["index"]): r for r in csv.DictReader(open(seq / "truth.csv"))}
    for r in ok:  # the truth columns are truth.csv's, the errors follow from them
        Pa = np.array([float(r[f"Pa_{c}"]) for c in "rgb"])
        Pa_true = np.array([float(truth[int(r["index"])][f"Pa_{c}"]) for c in "rgb"])
        np.testing.assert_allclose([float(r[f"Pa_true_{c}"]) for c in "rgb"], Pa_true, rtol=1e-5)
        # (10 significant digits in the CSV)
        assert float(r["Pa_rel_error"]) == pytest.approx(np.abs(Pa / Pa_true - 1).max(), abs=1e-8)
        assert float(r["ms_total"]) > 0 and r["sun_visible"] in ("true", "false")
    assert rows[0]["sun_maps_rebuilt"] == "true" and rows[0]["smooth_maps_rebuilt"] == "true"
    # 4 minutes later the sun moved ~1°: sharp maps again, the smooth ones kept
    assert rows[2]["sun_maps_rebuilt"] == "true" and rows[2]["smooth_maps_rebuilt"] == "false"
    assert not list(out.rglob("*.tmp"))


def test_realtime_pacing_drops_frames_it_cannot_keep_up_with(
    parking_sequence, offline_quick_parking, parking_augmenter, tmp_path
):

    seq = _long_copy(parking_sequence, tmp_path / "seq", 12, dt_s=0.5)
    kw = dict(offline=offline_quick_parking, progress=False, augmenter=parking_augmenter)
    # 1× speed: frames due every 0.5 s, each takes far less once the sun maps exist
    opts = ReplayOptions(video=False, realtime=True, speed=1.0)
    slow = replay(ROOT / "scenes" / "parking", seq, tmp_path / "slow", opts, **kw)
    assert slow["seconds"] >= 11 * 0.5  # paced: the last frame waits for its due time
    # 10 000×: a frame is due every 50 µs — nearly all are dropped, and the count says so
    opts = dataclasses.replace(opts, speed=1e4)
    fast = replay(ROOT / "scenes" / "parking", seq, tmp_path / "fast", opts, **kw)
    rows = _rows(tmp_path / "fast" / "replay.csv")
    assert fast["dropped"] == sum(r["status"] == "dropped" for r in rows)
    # every frame but the last (never dropped: no successor) and at most the first, which may
    # start before its successor is due, is dropped
    assert fast["processed"] + fast["dropped"] == 12 and fast["processed"] <= 2
    assert slow["dropped"] == 0  # the pre-roll built the sun maps before the clock started
    # an augmenter made with other options, or for other maps, is refused before any work
    other = dataclasses.replace(opts, augment=dataclasses.replace(opts.augment, plan=False))
    with pytest.raises(ValueError, match="options differ"):
        replay(ROOT / "scenes" / "parking", seq, tmp_path / "x", other, **kw)
    with pytest.raises(ValueError, match="is for"):
        replay(ROOT / "scenes" / "courtyard", seq, tmp_path / "x", opts, **kw)
    with pytest.raises(ValueError, match="reads"):
        replay(ROOT / "scenes" / "parking", seq, tmp_path / "x", opts,
               **{**kw, "offline": tmp_path})  # fmt: skip
    assert not (tmp_path / "x").exists()


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_replay(seq, out, offline, n_rows: int, *, session: bool):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    scene = str(ROOT / "scenes" / "parking")
    cmd = [sys.executable, "-m", "ibl_dr.cli.main", "replay", scene, str(seq), "--out", str(out),
           "--offline", str(offline), "--quiet", "--every", "5"]  # fmt: skip
    log = open(out.parent / "replay.log", "wb")
    # Ctrl-C as a user at a terminal sends it: a shell's background job (``make test &``)
    # ignores SIGINT, and a child would inherit that, so the default is restored for it
    p = subprocess.Popen(cmd, env=env, cwd=ROOT, start_new_session=session, stdout=log,
                         stderr=subprocess.STDOUT, preexec_fn=_default_sigint)  # fmt: skip
    deadline = time.monotonic() + 240
    csv_f = out / "replay.csv"
    while time.monotonic() < deadline:
        if csv_f.is_file() and csv_f.read_text().count("\n") > n_rows:
            return p
        if p.poll() is not None:
            pytest.fail(f"replay ended early: {(out.parent / 'replay.log').read_text()[-2000:]}")
        time.sleep(0.05)
    p.kill()
    pytest.fail("replay made no progress in 240 s")


def test_ctrl_c_leaves_complete_outputs(parking_sequence, offline_quick_parking, tmp_path):
    seq = _long_copy(parking_sequence, tmp_path / "seq", 400)
    out = tmp_path / "out"
    p = _start_replay(seq, out, offline_quick_parking, 10, session=False)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=60) == 130
    rep = json.loads((out / "replay.json").read_text())
    rows = _rows(out / "replay.csv")
    assert rep["interrupted"] and 10 <= rep["processed"] == len(rows) < 400
    assert _video_frames(out / "replay.mp4") == rep["processed"]


def test_kill_9_leaves_valid_files(parking_sequence, offline_quick_parking, tmp_path):
    seq = _long_copy(parking_sequence, tmp_path / "seq", 400)
    out = tmp_path / "out"
    p = _start_replay(seq, out, offline_quick_parking, 20, session=True)
    os.killpg(p.pid, signal.SIGKILL)  # the replay and its ffmpeg, mid-stream
    p.wait(timeout=30)
    rows = _rows(out / "replay.csv")
    assert len(rows) >= 20
    # fragmented MP4: readable, up to the last whole fragment. A fragment closes at each
    # keyframe (every 8 frames), so ≤ 8 frames wait in the open fragment, and ≤ 8 more may be
    # in the pipe to ffmpeg or its encoder when both are killed
    n = _video_frames(out / "replay.mp4")
    assert len(rows) - 16 <= n <= len(rows)
    for png in (out / "frames").glob("*.png"):  # atomic: each PNG is whole
        import imageio.v3 as iio

        assert iio.imread(png).shape == (480, 640, 3)
    assert not (out / "replay.json").exists() or json.loads((out / "replay.json").read_text())


def test_memory_stays_flat_over_a_long_sequence(parking_sequence, offline_quick_parking, tmp_path):
    # a fresh Augmenter, made while traced: maps it replaces were traced too
    import tracemalloc

    from ibl_dr.augment.augmenter import Augmenter
    from ibl_dr.scene.spec import load_scene

    seq = _long_copy(parking_sequence, tmp_path / "seq", 240)
    traced = {}
    tracemalloc.start()
    try:
        with Augmenter(load_scene(ROOT / "scenes" / "parking"), offline_quick_parking) as aug:

            def on_frame(row):  # with the look-ahead idle: its scratch memory is not held
                aug.ahead.wait()
                traced[int(row["index"])] = tracemalloc.get_traced_memory()[0]

            replay(ROOT / "scenes" / "parking", seq, tmp_path / "out", ReplayOptions(every=50),
                   offline=offline_quick_parking, progress=False, on_frame=on_frame,
                   augmenter=aug)  # fmt: skip
    finally:
        tracemalloc.stop()
    # frames 40…239, step by step: a few steps are one-time (the overcast sky made on the first
    # frame that selects it; at a switch of the sun maps, the maps it replaces released and the
    # next sun's made ahead, augment/lookahead.py), each about two float64 RGB images of the
    # 512×256 env map (6.3 MB); every other frame adds only what the summary keeps (a few floats)
    d = np.diff([traced[k] for k in range(40, 240)])
    one_time = np.argsort(np.abs(d))[-4:]
    assert np.abs(d[one_time]).max() < 2 * 6.3e6
    assert np.delete(d, one_time).sum() < 200 * 2048


def test_first_ctrl_c_asks_to_stop_the_second_interrupts_an_ignored_one_stays_ignored():

    before = signal.getsignal(signal.SIGINT)
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        stop = _StopOnSigint()
        stop.install()
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested  # the replay stops between two frames
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        stop.restore()
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # nohup, a background job
        stop = _StopOnSigint()
        stop.install()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        stop.restore()
    finally:
        signal.signal(signal.SIGINT, before)


def test_replay_options_check_themselves():

    with pytest.raises(ValueError, match="every"):
        ReplayOptions(every=0)
    with pytest.raises(ValueError, match="speed"):
        ReplayOptions(realtime=True)
    o = ReplayOptions(evaluate_at=[3, 1, 3])
    assert o.evaluate_at == {1, 3} and o.augment.sun_threshold_deg == 0.5
