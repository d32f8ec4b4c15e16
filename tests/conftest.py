"""Test configuration: Hypothesis is derandomised under CI (``CI=true``) so a landing run is
reproducible; locally it explores new examples each run. Shared fixtures: the quick offline
maps of the parking scene (``offline_quick_parking``)."""

import fcntl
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
    """The offline maps of ``scenes/parking`` (``profile="quick"``), made once per test run —
    by the first pytest-xdist worker that asks, the others waiting on a file lock (≈ 20–60 s;
    needs Mitsuba and GL: mark the tests that use it ``mitsuba`` and ``gl``). Returns the
    folder; treat it as read-only."""

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # shared by the run's workers
    out = root / "offline_quick_parking"
    with open(root / "offline_quick_parking.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = root / "offline_quick_parking.done"
        if not done.is_file():
            run_offline(ROOT / "scenes" / "parking", out, profile="quick", progress=False)
            done.touch()
    return out
