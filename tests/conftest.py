"""Shared test settings: where the shared data lives, and what a missing copy means.

Tests marked `needs_data` use ../shared/data (or $TOPOMEM_DATA). Without it they are skipped on a
developer's machine, but in CI (CI=true) a missing copy is a failure: a run that skipped the data
tests is not green.
"""

import math
import os
from pathlib import Path

import numpy as np
import pytest

from topomem.slam.geometry import relative_pose, wrap_angle

DATA = Path(os.environ.get("TOPOMEM_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_data: uses the shared COLD and CARMEN data (../shared/data)")


def pytest_runtest_setup(item):
    if item.get_closest_marker("needs_data") is None or (DATA / "cold").is_dir():
        return
    msg = f"shared data not found at {DATA}"
    if in_ci():
        pytest.fail(f"{msg}: in CI the data tests must run (set TOPOMEM_DATA or provide ../shared/data)",
                    pytrace=False)
    pytest.skip(msg)


def drifting_odometry(truth, rad_per_m=0.03):
    """Odometry that turns too much, a little per metre: positions drift off the truth (N x 3)."""
    out = np.empty_like(truth)
    out[0] = truth[0]
    for i in range(1, len(truth)):
        inc = relative_pose(truth[i - 1], truth[i])
        d = math.hypot(inc[0], inc[1])
        c, s = math.cos(out[i - 1, 2]), math.sin(out[i - 1, 2])
        out[i, 0] = out[i - 1, 0] + c * inc[0] - s * inc[1]
        out[i, 1] = out[i - 1, 1] + s * inc[0] + c * inc[1]
        out[i, 2] = wrap_angle(out[i - 1, 2] + inc[2] + rad_per_m * d)
    return out


def look(p):
    """Features a smooth function of position (18 values): each stretch of a route looks like itself."""
    k = np.arange(1, 7)
    return np.concatenate([np.sin(k * p[0] / 1.5), np.cos(k * p[1] / 1.5), np.sin(k * (p[0] + p[1]) / 2.0)])

