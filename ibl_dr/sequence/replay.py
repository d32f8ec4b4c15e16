"""``ibl-dr replay``: a sequence augmented frame by frame, as the live system would run it.

Per frame (Jensen, Andersen & Madsen 2006, the per-frame loop): read the frame; estimate ``Pa``,
``Pd`` (folded into a :class:`~ibl_dr.perframe.temporal.TemporalFilter` unless
:attr:`ReplayOptions.filter` is off); the effect planner decides what runs; the per-sun maps are
rebuilt only when the sun moved; the probes near the objects are updated; the objects are
rendered and composited (:class:`ibl_dr.augment.augmenter.Augmenter`). The per-sun maps of the
next switch are made beside the frame loop at the sequence's cadence
(:mod:`ibl_dr.augment.lookahead`); each row records the sun its sharp maps were made for
(``maps_l_*``) and whether they were made ahead.

Outputs in ``OUT``, streamed so a sequence of any length runs in flat memory: ``replay.csv`` (one
flushed row per frame, :data:`CSV_COLUMNS`), ``replay.mp4`` (fragmented H.264, playable up to its
last fragment), ``frames/NNNNNN.png`` every ``every`` frames (one exposure for the sequence),
``replay.json`` (the summary, written atomically at the end, also after Ctrl-C) and
``eval/NNNNNN/`` (the evaluated frames' images). A frame that cannot be read is reported and
skipped; a real-time replay paces the frames to their timestamps and drops those it cannot keep
up with. Times in UTC, durations in ms, ``Pa``/``Pd`` in the frame's unit. Details and
measurements: docs/SEQUENCE.md.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibl_dr.augment.augmenter import Augmenter, AugmentOptions
from ibl_dr.core.display import auto_exposure, to_display
from ibl_dr.core.io import json_safe, write_json_atomic, write_png
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import cache_dir, default_offline_dir
from ibl_dr.evaluate.metrics import regions_of
from ibl_dr.evaluate.references import cached_reference
from ibl_dr.evaluate.score import score_frame, write_score_images
from ibl_dr.evaluate.skies import sky_state
from ibl_dr.perframe.temporal import TemporalFilter
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import sun_positions
from ibl_dr.sequence.folder import read_or_error, read_sequence, truth_of

log = logging.getLogger(__name__)

#: A live frame slower than this (ms) is counted in the summary (``frames_over_slow_ms``).
SLOW_FRAME_MS = 150.0

#: The timed stages of a frame (``ms_*`` columns; ``total`` their sum).
STAGES = ("read", "estimate", "sun_maps", "plan", "probes", "occlusion", "render", "total")

CSV_COLUMNS = (
    ["index", "time_utc", "status", "l_x", "l_y", "l_z", "sun_elevation_deg"]
    + [f"{q}_{c}" for q in ("Pa", "Pa_sigma", "Pd", "Pd_sigma") for c in "rgb"]
    + ["sun_visible", "reason", "effects", "sun_maps_rebuilt", "smooth_maps_rebuilt"]
    + ["maps_l_x", "maps_l_y", "maps_l_z", "sun_maps_made_ahead"]
    + ["probes_updated"]
    + [f"ms_{s}" for s in STAGES]
    + [f"{q}_true_{c}" for q in ("Pa", "Pd") for c in "rgb"]
    + ["Pa_rel_error", "Pd_rel_error", "Pa_raw_rel_error", "Pd_raw_rel_error", "true_sun_scale"]
)


#: The images :func:`evaluate_frame` writes per frame.
EVAL_IMAGES = ("augmented", "reference", "delta_e")


class _RowWriter:
    """``replay.csv``, one flushed row at a time."""

    def __init__(self, path: Path):
        self.f = open(path, "w", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=CSV_COLUMNS, extrasaction="raise")
        self.w.writeheader()
        self.f.flush()

    def write(self, row: dict) -> None:
        self.w.writerow({k: _cell(row.get(k)) for k in CSV_COLUMNS})
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else f"{float(v):.10g}"
    return v


class _Video:
    """A fragmented H.264 MP4 fed one frame at a time (imageio-ffmpeg): a keyframe, and so a
    fragment, every 8 frames, no encoder look-ahead — a killed run loses at most the last 8;
    x264's ``ultrafast`` preset, so the encoder (a process beside the frame loop) takes a
    twelfth of the CPU of its default preset at the same quality (docs/SEQUENCE.md)."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        import imageio_ffmpeg

        self.gen = imageio_ffmpeg.write_frames(
            str(path), size, fps=fps, codec="libx264", pix_fmt_out="yuv420p", quality=8,
            macro_block_size=1, output_params=["-movflags", "frag_keyframe+empty_moov", "-g", "8",
                                                "-tune", "zerolatency",
                                                "-preset", "ultrafast"],
        )  # fmt: skip
        self.gen.send(None)
        self.frames = 0

    def write(self, rgb8: np.ndarray) -> None:
        self.gen.send(np.ascontiguousarray(rgb8))
        self.frames += 1

    def close(self) -> None:
        self.gen.close()


class _StopOnSigint:
    """Between :meth:`install` and :meth:`restore` (in the main thread), a first SIGINT
    (Ctrl-C) only sets ``requested``: the replay stops between two frames, so the CSV, the MP4
    (closed by ffmpeg, not killed mid-fragment) and the JSON hold the same frames. A second
    SIGINT raises :class:`KeyboardInterrupt` at once."""

    def __init__(self):
        self.requested = False
        self._old = None

    def install(self) -> None:
        """Take over SIGINT, unless it is ignored (``nohup``, a shell's background job)."""
        main = threading.current_thread() is threading.main_thread()
        if main and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            self._old = signal.signal(signal.SIGINT, self._handler)

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


class _Window:
    """A live matplotlib window, when a display exists."""

    def __init__(self):
        import matplotlib.pyplot as plt

        self.plt = plt
        plt.ion()
        self.fig, self.ax = plt.subplots()
        self.im = None

    def show(self, rgb8, title: str) -> None:
        if self.im is None:
            self.im = self.ax.imshow(rgb8)
            self.ax.axis("off")
        else:
            self.im.set_data(rgb8)
        self.ax.set_title(title, fontsize=9)
        self.plt.pause(0.001)

    def close(self) -> None:
        self.plt.close(self.fig)


def _rel_error(x, truth):
    if truth is None or x is None:
        return None
    t = np.asarray(truth, dtype=np.float64)
    if not np.all(t > 0):
        return None
    return float(np.max(np.abs(np.asarray(x) / t - 1)))


def _row_for(entry, a, truth, ms_read: float, cloud_threshold: float) -> dict:
    """The CSV row of one augmented frame; ``Pd`` errors only where the truth's sun is out
    (``sun_scale ≥ cloud_threshold``: behind a cloud ``Pd`` is small and not what is used)."""
    r, e = a.result, a.result.estimate
    l = r.sun.direction if r.sun.above_horizon else np.full(3, np.nan)
    row = {"index": entry.index, "time_utc": entry.time.isoformat(), "status": "ok",
           "l_x": l[0], "l_y": l[1], "l_z": l[2],
           "sun_elevation_deg": r.sun.elevation_deg, "sun_visible": e.sun_visible,
           "reason": e.reason, "sun_maps_rebuilt": r.basis_recomputed}  # fmt: skip
    if r.l is not None:  # the sun the frame's sharp maps were made for
        row.update(maps_l_x=r.l[0], maps_l_y=r.l[1], maps_l_z=r.l[2])
    for q, v in (("Pa", e.Pa), ("Pa_sigma", e.Pa_sigma), ("Pd", e.Pd), ("Pd_sigma", e.Pd_sigma)):
        for c, x in zip("rgb", v, strict=True):
            row[f"{q}_{c}"] = float(x)
    lit = a.lighting
    eff = [n for n in ("sun", "real_shadows", "virtual_shadows") if getattr(lit, n)]
    if a.plan is not None:
        row["probes_updated"] = None if a.plan.probes is None else int(np.size(a.plan.probes))
    row["effects"] = ";".join(eff) or "ambient only"
    for k, v in a.ms.items():
        row[f"ms_{k}"] = v
    row["ms_read"] = ms_read
    row["ms_total"] = ms_read + sum(a.ms.values())
    if truth is not None:
        for q in ("Pa", "Pd"):
            for c, x in zip("rgb", truth[q], strict=True):
                row[f"{q}_true_{c}"] = float(x)
        row["true_sun_scale"] = truth["sun_scale"]
        row["Pa_rel_error"] = _rel_error(e.Pa, truth["Pa"])
        row["Pa_raw_rel_error"] = _rel_error(a.raw_estimate.Pa, truth["Pa"])
        if truth["sun_scale"] >= cloud_threshold:
            row["Pd_rel_error"] = _rel_error(e.Pd, truth["Pd"])
            row["Pd_raw_rel_error"] = _rel_error(a.raw_estimate.Pd, truth["Pd"])
    return row


def _median(v):
    v = [x for x in v if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else None


def _percentile(v, q):
    v = [x for x in v if x is not None and math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


class _Stats:
    """What the summary needs, a few numbers per frame."""

    def __init__(self):
        self.ms = {}
        self.err = {k: [] for k in ("Pa", "Pd", "Pa_raw", "Pd_raw")}
        self.processed = 0
        self.skipped = []
        self.dropped = 0
        self.cloud = {"truth_cloudy": 0, "flagged": 0, "agree": 0, "frames": 0}
        self.cloud.update(flagged_true_sun_scale_max=None, visible_true_sun_scale_min=None)
        self.steady_ms = []
        self.walls_seen, self.wall_max, self.slow = 0, 0.0, 0
        self.slowest = []  # the five slowest frames after the first, with their stages
        self.rebuilds = {"sharp": 0, "smooth": 0}

    def frame_wall(self, row: dict, ms: float) -> None:
        """The whole loop body's ms of a processed frame (read to the last write): the
        frames with no sun-map rebuild of any tier make the steady fps; every frame after the
        first (which builds the maps from nothing) the slowest frame, the count over
        :data:`SLOW_FRAME_MS` and the five slowest with their stages."""
        if not row["sun_maps_rebuilt"] and not row.get("smooth_maps_rebuilt"):
            self.steady_ms.append(ms)
        if self.walls_seen:
            self.wall_max = max(self.wall_max, ms)
            self.slow += ms > SLOW_FRAME_MS
            stages = {k: row[f"ms_{k}"] for k in STAGES if row.get(f"ms_{k}") is not None}
            self.slowest.append({"index": row["index"], "ms": ms, "stages": stages})
            self.slowest = sorted(self.slowest, key=lambda f: -f["ms"])[:5]
        self.walls_seen += 1

    def add(self, row: dict, cloud_threshold: float) -> None:
        self.processed += 1
        for k in STAGES:
            if row.get(f"ms_{k}") is not None:
                self.ms.setdefault(k, []).append(row[f"ms_{k}"])
        self.rebuilds["sharp"] += bool(row["sun_maps_rebuilt"])
        self.rebuilds["smooth"] += bool(row.get("smooth_maps_rebuilt"))
        for k in self.err:
            if row.get(f"{k}_rel_error") is not None:
                self.err[k].append(row[f"{k}_rel_error"])
        if row.get("true_sun_scale") is not None:
            k = row["true_sun_scale"]
            cloudy = k < cloud_threshold
            flagged = not row["sun_visible"]
            c = self.cloud
            c["frames"] += 1
            c["truth_cloudy"] += cloudy
            c["flagged"] += flagged
            c["agree"] += cloudy == flagged
            key = "flagged_true_sun_scale_max" if flagged else "visible_true_sun_scale_min"
            pick = max if flagged else min
            c[key] = k if c.get(key) is None else pick(c[key], k)


@dataclass(frozen=True)
class ReplayOptions:
    """How :func:`replay` runs. ``every``: a PNG every that many frames; ``realtime``: pace the
    frames to their timestamps, ``speed`` sequence seconds per wall second; ``filter``: fold the
    estimates into a :class:`~ibl_dr.perframe.temporal.TemporalFilter`; ``video``: write
    ``replay.mp4`` at ``fps``; ``max_frames``: at most that many frames; ``show``: a live window
    when a display exists; ``cloud_threshold``: the true ``sun_scale`` below which a frame counts
    as cloudy (no ``Pd`` error); ``evaluate_at``: frame indices compared with a path-traced
    reference (:func:`evaluate_frame`) of ``reference_spp`` per pass and at most
    ``reference_passes`` passes; ``augment``: the augmenter's options (its
    ``sun_threshold_deg``: how far the sun moves before the per-sun maps are rebuilt)."""

    every: int = 10
    realtime: bool = False
    speed: float | None = None
    filter: bool = True
    video: bool = True
    fps: float = 8.0
    max_frames: int | None = None
    show: bool = False
    cloud_threshold: float = 0.3
    evaluate_at: frozenset = frozenset()
    reference_spp: int = 128
    reference_passes: int = 2
    augment: AugmentOptions = field(default_factory=AugmentOptions)

    def __post_init__(self):
        if self.every < 1:
            raise ValueError(f"every must be ≥ 1, got {self.every}")
        if self.realtime and not (self.speed and self.speed > 0):
            raise ValueError(
                f"realtime replay needs speed > 0 (sequence s per wall s), got {self.speed}"
            )
        object.__setattr__(self, "evaluate_at", frozenset(int(i) for i in self.evaluate_at))


def replay(scene_path, seq_path, out, options: ReplayOptions | None = None, *, offline=None,
           progress: bool = True, on_frame=None,
           augmenter: Augmenter | None = None) -> dict:  # fmt: skip
    """Replay the sequence at ``seq_path`` on the scene at ``scene_path`` into ``out`` (module
    docstring) with ``options`` (default :class:`ReplayOptions`'s) and the offline maps in
    ``offline`` (default the scene's); returns the summary (also ``out/replay.json``).
    ``on_frame``: called with each CSV row (a dict) once it is written. The evaluated frames
    (EXR sequences with ``truth.csv``) are not counted in the fps. ``augmenter``: one already
    made for this scene and maps with ``options.augment`` (its per-sun maps are reused, it is
    left open; several sequences replayed in one session), else a new one."""

    options = options or ReplayOptions()
    scene = load_scene(scene_path)
    offline = Path(offline) if offline else default_offline_dir(scene.name)
    if augmenter is not None:
        _check_augmenter(augmenter, scene, offline, options.augment)
    seq = read_sequence(seq_path, scene=scene)
    if options.evaluate_at and (seq.encoding != "exr" or not seq.truth):
        raise ValueError(
            f"{seq.root}: evaluation needs an EXR sequence with truth.csv (ibl-dr sequence)"
        )
    out = Path(out)
    _clear_outputs(out)
    run = _Replay(scene, seq, out, options, on_frame)
    summary = json_safe(run.run(offline, progress, sequence=str(Path(seq_path)),
                                augmenter=augmenter))  # fmt: skip
    write_json_atomic(out / "replay.json", summary)
    return summary


def _check_augmenter(aug: Augmenter, scene, offline: Path, options: AugmentOptions) -> None:
    """A ValueError unless ``aug`` was made for ``scene``, the maps in ``offline`` and
    ``options``."""
    if Path(aug.scene.file).resolve() != Path(scene.file).resolve():
        raise ValueError(f"replay: the augmenter is for {aug.scene.file}, not {scene.file}")
    if aug.offline_dir.resolve() != offline.resolve():
        raise ValueError(f"replay: the augmenter reads {aug.offline_dir}, not {offline}")
    if aug.options != options:
        raise ValueError("replay: the augmenter's options differ from options.augment")


class _Replay:
    """One replay's outputs, counters and clocks (:func:`replay`)."""

    def __init__(self, scene, seq, out: Path, options: ReplayOptions, on_frame):
        self.scene, self.seq, self.out, self.o, self.on_frame = scene, seq, out, options, on_frame
        W, H = scene.camera.resolution
        self.hw = (H, W)
        self.stats = _Stats()
        self.temporal = TemporalFilter() if options.filter else None
        # one display exposure for the whole replay (PNG frames are already relative to their
        # clipping level; an EXR sequence's unit is arbitrary): the first frame's log-average
        self.exposure = None
        n = len(seq)
        self.n_total = n if options.max_frames is None else min(n, int(options.max_frames))
        self.evaluations, self.eval_s = [], 0.0
        self.prev_t = None
        self.t_seq0 = seq.frames[0].time
        self.t_clock0 = None  # the pacing clock: moved on by the evaluations' time
        self.rows = self.vid = self.win = None
        # the solar positions of every frame, in one call (per frame it costs a few ms)
        self.suns = sun_positions(scene.site, [f.time for f in seq.frames[: self.n_total]])

    def run(self, offline: Path, progress: bool, *, sequence: str, augmenter=None) -> dict:
        """Replay every frame (Ctrl-C stops between two frames); returns the summary."""
        from tqdm import tqdm

        t_setup = t_wall0 = time.perf_counter()
        interrupted = False
        bar = tqdm(total=self.n_total, disable=not progress, desc="replay", unit="frame")
        stop = _StopOnSigint()
        try:
            stop.install()
            self._open_outputs()
            if augmenter is not None:  # the caller's: left open
                ctx = contextlib.nullcontext(augmenter)
            else:
                ctx = Augmenter(self.scene, offline, self.o.augment)
            with ctx as aug:
                if self.o.realtime:  # pre-roll: the first frame's sun maps, before the clock
                    _warm(aug, self.seq, self.hw)
                t_wall0 = self.t_clock0 = time.perf_counter()
                for k in range(self.n_total):
                    if stop.requested:
                        raise KeyboardInterrupt
                    self._step(aug, k)
                    bar.update()
        except KeyboardInterrupt:
            interrupted = True
            log.warning("replay: interrupted; the outputs so far are complete")
        finally:
            stop.restore()
            bar.close()
            self._close_outputs()
        wall = time.perf_counter() - t_wall0 - self.eval_s
        return self._summary(sequence, interrupted, wall, t_wall0 - t_setup)

    def _open_outputs(self) -> None:
        if self.o.show:
            if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
                self.win = _Window()
            else:
                log.warning("replay: no display ($DISPLAY unset): no live window")
        self.rows = _RowWriter(self.out / "replay.csv")
        if self.o.video:
            self.vid = _Video(self.out / "replay.mp4", self.hw[::-1], self.o.fps)

    def _close_outputs(self) -> None:
        for f in (self.rows, self.vid, self.win):
            if f is not None:
                f.close()

    def _due(self, k: int) -> float:
        """The wall-clock time frame ``k`` is due at."""
        return (
            self.t_clock0 + (self.seq.frames[k].time - self.t_seq0).total_seconds() / self.o.speed
        )

    def _step(self, aug, k: int) -> None:
        """Frame ``k``: dropped (late), skipped (unreadable) or augmented."""
        entry = self.seq.frames[k]
        if self.o.realtime:
            late = k + 1 < len(self.seq) and time.perf_counter() > self._due(k + 1)
            if late:  # the next frame is already due: drop this one unread
                self.stats.dropped += 1
                self.rows.write({"index": entry.index, "time_utc": entry.time.isoformat(),
                                 "status": "dropped"})  # fmt: skip
                return
            if (wait := self._due(k) - time.perf_counter()) > 0:
                time.sleep(wait)
        t_frame = time.perf_counter()
        frame = read_or_error(entry, self.hw)
        ms_read = 1e3 * (time.perf_counter() - t_frame)
        if isinstance(frame, Exception):
            msg = f"skipped: {frame}"
            log.warning("replay: frame %d: %s", entry.index, msg)
            self.stats.skipped.append({"index": entry.index, "reason": str(frame)})
            self.rows.write({"index": entry.index, "time_utc": entry.time.isoformat(),
                             "status": msg})  # fmt: skip
            return
        self._augment(aug, k, entry, frame, ms_read, t_frame)

    def _augment(self, aug, k, entry, frame, ms_read: float, t_frame: float) -> None:
        """Augment a read frame, write its row, video frame and PNG, evaluate it if asked."""
        o = self.o
        dt = 0.0 if self.prev_t is None else (entry.time - self.prev_t).total_seconds()
        smooth0, ahead0 = _smooth_in_use(aug), aug.estimator.cache.ahead_used
        a = aug.frame(frame, self.suns[k], temporal=self.temporal, dt_s=dt)
        smooth = _smooth_in_use(aug)
        self.prev_t = entry.time
        if self.exposure is None:
            self.exposure = auto_exposure(frame.I)
        shown = self.vid is not None or self.win is not None or k % o.every == 0
        rgb8 = to_display(a.hdr, exposure=self.exposure) if shown else None  # only if used
        row = _row_for(entry, a, truth_of(self.seq, entry.index), ms_read, o.cloud_threshold)
        row["smooth_maps_rebuilt"] = any(x is not y for x, y in zip(smooth, smooth0, strict=True))
        row["sun_maps_made_ahead"] = aug.estimator.cache.ahead_used > ahead0
        self.rows.write(row)
        self.stats.add(row, o.cloud_threshold)
        if self.on_frame is not None:
            self.on_frame(row)
        if self.vid is not None:
            self.vid.write(rgb8)
        if k % o.every == 0:
            write_png(self.out / "frames" / f"{entry.index:06d}.png", rgb8)
        if entry.index in o.evaluate_at:
            t_ev = time.perf_counter()
            if aug.ahead is not None:  # no Mitsuba work on the worker beside the reference's
                aug.ahead.wait()
            self.evaluations.append(
                evaluate_frame(self.scene, self.seq, entry, frame, a, self.out / "eval",
                               spp=o.reference_spp, passes=o.reference_passes)
            )  # fmt: skip
            dt_ev = time.perf_counter() - t_ev
            self.eval_s += dt_ev
            self.t_clock0 += dt_ev  # frames due meanwhile are not dropped for it
        if self.win is not None:
            self.win.show(rgb8, f"{entry.time.isoformat()}  Pa {np.round(a.result.estimate.Pa, 3)}")
        self.stats.frame_wall(row, 1e3 * (time.perf_counter() - t_frame))

    def _summary(self, sequence: str, interrupted: bool, wall: float, setup_s: float) -> dict:
        o, stats = self.o, self.stats
        return {
            "scene": self.scene.name,
            "sequence": sequence,
            "machine": one_line(),
            "frames": self.n_total,
            "processed": stats.processed,
            "skipped": stats.skipped,
            "dropped": stats.dropped,
            "interrupted": interrupted,
            "realtime": o.realtime,
            "speed": o.speed if o.realtime else None,
            "sun_map_rebuilds": stats.rebuilds,
            "filter": o.filter,
            "seconds": wall,
            "setup_seconds": setup_s,
            "fps": stats.processed / wall if wall > 0 else None,
            "fps_steady": 1e3 / _median(stats.steady_ms) if stats.steady_ms else None,
            "frame_ms_max_after_first": stats.wall_max if stats.walls_seen > 1 else None,
            "frames_over_slow_ms": stats.slow,
            "slowest_frames": stats.slowest,
            "slow_ms": SLOW_FRAME_MS,
            "ms_median": {k: _median(v) for k, v in stats.ms.items()},
            "Pa_rel_error_median": _median(stats.err["Pa"]),
            "Pa_rel_error_p95": _percentile(stats.err["Pa"], 95),
            "Pd_rel_error_median": _median(stats.err["Pd"]),
            "Pd_rel_error_p95": _percentile(stats.err["Pd"], 95),
            "Pa_raw_rel_error_median": _median(stats.err["Pa_raw"]),
            "Pd_raw_rel_error_median": _median(stats.err["Pd_raw"]),
            "cloud_frames": stats.cloud,
            "cloud_threshold": o.cloud_threshold,
            "video_frames": None if self.vid is None else self.vid.frames,
            "evaluation": self.evaluations,
            "evaluation_seconds": self.eval_s,
        }


def _smooth_in_use(aug) -> tuple:
    """The smooth per-sun terms the frame's maps hold (the estimator's ``b`` and ``c_shape`` at
    its samples, the camera bounce): a frame after which they are other objects switched to new
    ones, wherever they were traced (at the frame, or ahead on the look-ahead worker)."""
    B = aug.estimator.cache.maps
    return (None if B is None else B.b, None if B is None else B.c_shape, aug.bounce.maps)


def _clear_outputs(out: Path) -> None:
    """Make ``out`` and drop what an earlier replay left there (its frame PNGs and
    evaluation folders), so nothing stale is mistaken for this run's."""
    import shutil

    (out / "frames").mkdir(parents=True, exist_ok=True)
    for p in (out / "frames").glob("[0-9]" * 6 + ".png"):
        p.unlink()
    if (out / "eval").is_dir():
        for d in (out / "eval").glob("[0-9]" * 6):
            shutil.rmtree(d)
    (out / "replay.json").unlink(missing_ok=True)


def _warm(aug, seq, hw) -> None:
    """Build the per-sun maps of the first readable frame (its result is dropped) and the other
    skies the estimate may switch to
    (:meth:`ibl_dr.augment.augmenter.Augmenter.prepare_other_skies`)."""

    for entry in seq.frames:
        frame = read_or_error(entry, hw)
        if not isinstance(frame, Exception):
            a = aug.frame(frame, entry.time)
            if a.result.sky == "shape" and a.result.l is not None:
                aug.prepare_other_skies(a.result.l)
            return


def evaluate_frame(scene, seq, entry, frame, a, out: Path, *, spp: int, passes: int) -> dict:
    """The replayed frame ``a`` against a reference by differential rendering under the frame's
    true lighting (``truth.csv``; :func:`ibl_dr.evaluate.score.score_frame`): ΔE2000 over the
    object and its shadow; writes ``augmented.png``, ``reference.png``, ``delta_e.png`` into
    ``out/NNNNNN``."""

    t = truth_of(seq, entry.index)
    state = sky_state(scene, t["l"], sun_scale=t["sun_scale"], sky_scale=t["sky_scale"])
    cache = cache_dir("references")
    ref = cached_reference(scene, state, frame.I, spp=spp, max_passes=passes, cache=cache)
    regions = regions_of(ref, a.layer, ref.R, frame.I)
    score = score_frame(a.hdr, ref, regions, additive=False, noise=False)
    write_score_images(out / f"{entry.index:06d}", score)
    m = score.metrics
    return {
        "index": entry.index,
        "time_utc": entry.time.isoformat(),
        "sun_scale": t["sun_scale"],
        "object_delta_e2000": m["object"]["delta_e2000_mean"],
        "shadow_delta_e2000": m["shadow"]["delta_e2000_mean"],
        "shadow_pixels": m["shadow"]["pixels"],
        "reference_spp": ref.spp,
        "images": {n: f"eval/{entry.index:06d}/{n}.png" for n in EVAL_IMAGES},
    }
