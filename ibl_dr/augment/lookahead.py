"""The per-sun maps of the frames to come, made beside the frame loop.

A sequence's frames come at a steady cadence and the sun's path is known from the solar model,
so the frame at which a sun-dependent cache (:class:`ibl_dr.offline.transport.SunMapCache`) will
next miss — the first whose sun is past the cache's threshold — is known when the frame before
it is done. :class:`LookAhead` runs that cache's computation for that frame's sun on one worker
thread while the frames in between are rendered; the miss then takes the maps as made (the same
maps a computation at the miss would make, when the frames keep the cadence), and a frame at an
unexpected time computes its own. The worker is one thread: the computations it runs share the
pipeline's objects, so they never run two at a time (a miss waits for a pending one first).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pandas as pd

from ibl_dr.scene.sun import Site, SunPosition, first_beyond, frame_suns

__all__ = ["LookAhead"]

_SAME = pd.Timedelta(milliseconds=1)  # two steps of a steady cadence differ by less


class LookAhead:
    """The frames' cadence (the last step between two frames' times, when steady) and the worker
    thread the computations ahead run on. :meth:`observe` each frame's sun; :meth:`beyond`
    predicts, for a cache with threshold ``threshold_deg``, the sun direction of its next miss."""

    def __init__(self, site: Site):
        self.site = site
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ibl_dr-look-ahead")
        self._t: pd.Timestamp | None = None
        self._step: pd.Timedelta | None = None
        self._steady = False
        self._suns = (None, None)  # ((start, step), the next frames' suns): worker only
        self.closed = False

    def observe(self, sun: SunPosition) -> bool:
        """Take the frame's time; whether a prediction can be made: the sun is up and the last
        two steps between frames were the same (a steady cadence; frames at scattered times,
        as an evaluation's states, would only have maps made for suns that never come)."""
        t = sun.time_utc
        if self._t is not None and t > self._t:
            self._steady = self._step is not None and abs(t - self._t - self._step) <= _SAME
            self._step = t - self._t
        if self._t is None or t > self._t:
            self._t = t
        return self._steady and bool(sun.above_horizon) and not self.closed

    def beyond(self, threshold_deg: float):
        """``l ↦`` the sun direction ``(3,)`` of the first frame to come, at the cadence, more
        than ``threshold_deg`` from ``l`` (None: none within 4096 frames, or the sun set)."""
        start, step = self._t, self._step

        def predict(l):
            if l is None:
                return None
            sun = first_beyond(self._frame_suns(start, step), l, threshold_deg)
            return None if sun is None else sun.direction

        return predict

    def _frame_suns(self, start: pd.Timestamp, step: pd.Timedelta):
        """The solar positions of the 4096 frames after ``start`` (made once per frame time for
        every cache's prediction; called on the worker only)."""
        if self._suns[0] != (start, step):
            self._suns = ((start, step), frame_suns(self.site, start, step, 4096))
        return self._suns[1]

    def submit(self, fn, *args):
        """``fn(*args)`` on the worker: its Future, or None once closed."""
        if self.closed:
            return None
        try:
            return self._pool.submit(fn, *args)
        except RuntimeError:  # shut down meanwhile
            return None

    def wait(self) -> None:
        """Return once everything submitted so far has run (the worker is idle)."""
        fut = self.submit(lambda: None)
        if fut is not None:
            fut.result()

    def close(self) -> None:
        """Drop what has not started, wait for what has."""
        self.closed = True
        self._pool.shutdown(wait=True, cancel_futures=True)
