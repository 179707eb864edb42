"""Input checks shared by `Memory` and the readers: bounds on what a frame may say.

Finite is not enough: one position of 1e155 m is finite but, once learned, squares to inf in the
distance pass and ruins the map for good. Every bound here is documented in the README.
"""

from __future__ import annotations

import math

import numpy as np

# |x|, |y| in metres. 100 km is larger than any site a map of places serves (a campus is a few
# km), and keeps scaled squared distances (2e5 m / l_p)^2 far from overflow and precise to 1e-3.
MAX_POSITION_M = 1e5
# Headings may be unwrapped by a logger; beyond this many radians it is not a heading.
MAX_HEADING_RAD = 1e4
MAX_LABEL_CHARS = 1000
MAX_FEATURES = 65_536  # feature length a memory is built on at most (its layers' rows are allocated for it)


def is_complex(v) -> bool:
    return isinstance(v, (complex, np.complexfloating)) or (isinstance(v, np.ndarray) and np.iscomplexobj(v))


def check_position(p: np.ndarray, what: str = "position") -> None:
    """`p` holds finite coordinates; raise ValueError unless |x|, |y| <= MAX_POSITION_M."""
    if np.any(np.abs(p) > MAX_POSITION_M):
        raise ValueError(f"{what} {tuple(float(v) for v in p)} lies more than {MAX_POSITION_M:g} m from the origin: "
                         "not a position on a map (is it in metres?)")


def unit_norm(f: np.ndarray) -> np.ndarray:
    """f / |f| without overflow or underflow: features of 1e200 or 1e-300 keep their direction.
    An all-zero vector stays zero."""
    peak = float(np.max(np.abs(f)))
    if peak == 0.0:
        return f
    if 1e-150 < peak < 1e150:  # the norm lies in [peak, sqrt(n) peak]: no overflow, no underflow
        return f / float(np.linalg.norm(f))
    g = f / peak  # now max |g| = 1
    return g / float(np.linalg.norm(g))


def check_time_order(last_time: float | None, time) -> None:
    if time is not None and last_time is not None and float(time) < last_time:
        raise ValueError(f"time runs backwards: {float(time)!r} s after {last_time!r} s "
                         "(call reset_context() before a new run)")


def check_label_text(label: str) -> None:
    if len(label) > MAX_LABEL_CHARS:
        raise ValueError(f"label has {len(label)} characters; at most {MAX_LABEL_CHARS}")
    try:
        label.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError(f"label {label!r} is not valid text (a lone surrogate cannot be saved as UTF-8)") from None


def check_pose_line(where: str, x: float, y: float, heading: float, time: float | None = None) -> None:
    """A reader's line: finite values within the bounds, else ValueError naming file:line."""
    vals = (x, y, heading) + (() if time is None else (time,))
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{where}: pose or time is not finite: {vals}")
    if abs(x) > MAX_POSITION_M or abs(y) > MAX_POSITION_M:
        raise ValueError(f"{where}: position ({x:g}, {y:g}) lies more than {MAX_POSITION_M:g} m from the origin")
    if abs(heading) > MAX_HEADING_RAD:
        raise ValueError(f"{where}: heading {heading:g} rad is not an angle")


MAX_BEAMS = 100_000


def real_array(value, what: str, shape_text: str) -> np.ndarray:
    """`value` as a float64 array; a ValueError naming `what` for complex or non-numeric input."""
    if is_complex(value) or (isinstance(value, (list, tuple)) and any(is_complex(v) for v in value)):
        raise ValueError(f"{what} must be real numbers, got complex values")
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {shape_text}, got {type(value).__name__}") from None


def check_laser(laser) -> np.ndarray | None:
    """A scan's ranges as a 1-D float array (None stays None). NaN, inf, zero and negative
    ranges are kept: they read as no return."""
    if laser is None:
        return None
    r = real_array(laser, "laser", "a 1-D array of ranges in metres")
    if r.ndim != 1 or not 3 <= r.size <= MAX_BEAMS:
        raise ValueError(f"laser must be a 1-D array of 3 to {MAX_BEAMS} ranges, got shape {r.shape}")
    return r
