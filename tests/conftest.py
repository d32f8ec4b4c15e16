"""Test configuration: Hypothesis is derandomised under CI (``CI=true``) so a landing run is
reproducible; locally it explores new examples each run. Shared fixtures: the quick offline
maps of the parking scene (``offline_quick_parking``)."""

import os
from pathlib import Path

import pytest
from hypothesis import settings

from ibl_dr.cli.offline import run_offline

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def offline_quick_parking(tmp_path_factory) -> Path:
    """The offline maps of ``scenes/parking`` (``profile="quick"``), made once per test session
    (≈ 20–60 s; needs Mitsuba and GL: mark the tests that use it ``mitsuba`` and ``gl``).
    Returns the folder; treat it as read-only."""

    out = tmp_path_factory.mktemp("offline_quick_parking")
    run_offline(ROOT / "scenes" / "parking", out, profile="quick", progress=False)
    return out
