"""The lighting states ``ibl-dr evaluate`` and ``ibl-dr study`` score each scene under."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ibl_dr.evaluate.skies import sky_state
from ibl_dr.scene.sun import sun_position, sun_positions


@dataclass(frozen=True)
class LightingState:
    """One evaluation frame's lighting: ``label``, local ``clock`` time (HH:MM) on ``day``
    (ISO date; default the scene's capture day), ``sun_scale``, ``sky_scale``, and ``sky``: the
    scene's own sky when ``None``, else a ``[capture.truth]``-like table of another
    (:func:`ibl_dr.evaluate.skies.sky_state`)."""

    label: str
    clock: str
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    sky: dict | None = None
    day: str | None = None

    def when(self, scene) -> str:
        """The frame's local time at the site (ISO 8601, no offset)."""
        return f"{self.day or _local(scene, scene.capture.time).date().isoformat()}T{self.clock}:00"

    def state(self, scene):
        """``(when, sky state)`` of this frame at ``scene``."""

        when = self.when(scene)
        l = sun_position(scene.site, when).direction
        st = sky_state(scene, l, sun_scale=self.sun_scale, sky_scale=self.sky_scale,
                       sky=self.sky)  # fmt: skip
        return when, st


#: Other skies for the states (``match_Pa``: as bright as the scene's own sky at that sun).
CITY_OVERCAST = {"sky": "hdri", "file": "sky/city.exr", "heading_deg": 0.0, "match_Pa": True}


CIE_OVERCAST = {"sky": "cie", "type": 1, "Pa": [1.0, 1.0, 1.0], "match_Pa": True}


#: The lighting states of each embedded scene, on its capture day.
STATES = {
    "courtyard": [
        LightingState("morning", "10:00"),
        LightingState("noon", "13:00"),
        LightingState("afternoon", "17:30"),
        LightingState("cloud", "13:00", 0.2, 1.1),
    ],
    "parking": [
        LightingState("morning", "10:00"),
        LightingState("noon", "13:00"),
        LightingState("afternoon", "15:30"),
        LightingState("cloud", "13:00", 0.2, 1.1),
    ],
    # under the real sky of its capture (park.exr), the sun moved in azimuth at the capture's
    # elevation (a later day: the map turned with it is then still a real sky); the overcast
    # state under city.exr
    "plaza": [
        LightingState("clear", "17:09"),
        LightingState("sun moved 15°", "18:54", day="2026-04-10"),
        LightingState("thin cloud", "17:09", 0.35, 1.1),
        LightingState("overcast", "17:09", 0.0, 0.8, CITY_OVERCAST),
    ],
}

#: The states a ``quick`` run takes of each scene's (noon and the cloud for the sunsky scenes).
QUICK = (1, 3)


def _local(scene, t):
    return t.tz_convert(scene.site.timezone)


def from_scene(scene) -> list[LightingState]:
    """The scene's ``[[evaluate.states]]`` as lighting states."""
    out = []
    for s in scene.evaluate_states:
        t = _local(scene, s.time)
        out.append(LightingState(s.label, t.strftime("%H:%M"), s.sun_scale, s.sky_scale, s.sky,
                                 day=t.date().isoformat()))  # fmt: skip
    return out


def default_states(scene) -> list[LightingState]:
    """For a scene that names none: morning, noon (the sun's highest), afternoon (a quarter
    of the daylight after sunrise and before sunset) and a cloud over the sun at noon (sun ×
    0.2, sky × 1.1), on the capture day at the scene's site."""
    day = _local(scene, scene.capture.time).normalize()
    times = pd.date_range(day, day + pd.Timedelta(hours=24), freq="10min", inclusive="left")
    el = sun_positions(scene.site, times).elevation_deg
    up = np.flatnonzero(el > 0)
    if up.size == 0:
        raise ValueError(f"{scene.file}: the sun does not rise on the capture day at the site")
    a, b, noon = up[0], up[-1], int(np.argmax(el))
    picks = (("morning", a + (b - a) // 4), ("noon", noon), ("afternoon", b - (b - a) // 4))
    clock = {k: times[i].strftime("%H:%M") for k, i in picks}
    day_s = day.date().isoformat()
    return [LightingState(k, c, day=day_s) for k, c in clock.items()] + [
        LightingState("cloud", clock["noon"], 0.2, 1.1, day=day_s)
    ]


def states_of(scene, *, quick: bool = False, who: str = "evaluate") -> list[LightingState]:
    """The lighting states of ``scene``: its ``[[evaluate.states]]``, else the embedded scene's
    (:data:`STATES`), else :func:`default_states`; ``quick``: :data:`QUICK` of them (the first
    two of fewer). A ValueError naming ``who`` when the scene lacks what the evaluation needs
    (``albedo_truth`` on every surface: the test world's frames are path-traced with it)."""
    missing = [s.name for s in scene.surfaces if s.albedo_truth is None]
    if missing:
        raise ValueError(
            f"{who}: {scene.file}: surfaces {missing} have no albedo_truth; evaluation path-"
            "traces the test world's frames and references with the true albedo (docs/SCENES.md)"
        )
    if scene.evaluate_states:
        states = from_scene(scene)
    else:
        states = STATES.get(scene.name) or default_states(scene)
    if not quick:
        return list(states)
    return [states[i] for i in QUICK] if len(states) > max(QUICK) else list(states[:2])
