"""The lighting states ``ibl-dr evaluate`` and ``ibl-dr study`` score each scene under."""

from __future__ import annotations

from dataclasses import dataclass

from ibl_dr.evaluate.skies import sky_state
from ibl_dr.scene.sun import sun_position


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
        return f"{self.day or scene.capture.time.date().isoformat()}T{self.clock}:00"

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


def states_of(scene, *, quick: bool = False, who: str = "evaluate") -> list[LightingState]:
    """The lighting states of ``scene`` (:data:`STATES`; ``quick``: :data:`QUICK` of them);
    a ValueError naming ``who`` for a scene without states."""
    if scene.name not in STATES:
        raise ValueError(
            f"{who}: no lighting states for scene {scene.name!r}; known: {list(STATES)}"
        )
    states = STATES[scene.name]
    return [states[i] for i in QUICK] if quick else list(states)
