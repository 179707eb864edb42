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


_F64 = np.dtype(np.float64)


def _common_frame(features, position, n_features: int | None, peak_abs=None):
    """The common frame (float64 arrays of the right shapes, finite, features neither huge nor
    tiny) checked in a few operations, or None for anything else (the full checks then decide).
    `peak_abs(features)`: max |f| of a C-contiguous float64 array in one compiled pass (NaN for
    any NaN), or None for NumPy's."""
    if (type(features) is not np.ndarray or features.dtype != _F64 or features.ndim != 1
            or type(position) is not np.ndarray or position.dtype != _F64 or position.shape != (2,)
            or features.size != n_features):
        return None
    carray = features.flags.carray
    peak = peak_abs(features) if peak_abs is not None and carray else float(np.abs(features).max())
    if not (1e-150 < peak < 1e150):  # where unit_norm divides by the norm, sqrt(f . f); no inf
        return None
    x, y = position.tolist()
    if not (abs(x) <= MAX_POSITION_M and abs(y) <= MAX_POSITION_M):  # False for NaN
        return None
    norm = math.sqrt(float(features.dot(features)))
    # (the division waits for whoever needs the unit features: the frame kernels divide as they
    # copy them in, the same IEEE division)
    return (features, norm, position) if carray else (features / norm, 1.0, position)


def _number_or_none(v) -> bool:
    return v is None or (isinstance(v, float) and math.isfinite(v))


def checked_frame(features, position, heading, time, n_features: int | None = None, peak_abs=None,
                  fast: bool = True):
    """A frame's features and position checked for a memory built on `n_features` (None: not yet
    built): (g, norm, position), the unit features being g / norm. g is a C-contiguous writeable
    float64 array, the caller's own (then not written) or a fresh one (with norm 1.0). ValueError
    naming what is wrong. With `fast` the common frame takes a shorter check first, which gives
    the same result."""
    common = _common_frame(features, position, n_features, peak_abs) if fast else None
    if common is not None and _number_or_none(heading) and _number_or_none(time):
        return common
    f = real_array(features, "features", "a 1-D array of numbers")
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"features must be a non-empty 1-D array, got shape {f.shape}")
    if n_features is not None and f.size != n_features:
        raise ValueError(f"features have length {f.size}, this memory was built on length {n_features}")
    if not np.isfinite(f).all():
        raise ValueError("features contain NaN or inf")
    if is_complex(position) or (isinstance(position, (list, tuple)) and any(is_complex(v) for v in position)):
        raise ValueError("position must be real numbers (x, y) in metres, got complex values")
    try:
        p = np.asarray(position, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"position must be two numbers (x, y) in metres, got {position!r}") from None
    if p.shape != (2,):
        raise ValueError(f"position must be two numbers (x, y) in metres, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("position contains NaN or inf")
    check_position(p)
    for name, v in (("heading", heading), ("time", time)):
        if v is not None and (isinstance(v, bool) or is_complex(v) or not isinstance(v, (int, float, np.number))
                              or not math.isfinite(v)):
            raise ValueError(f"{name} must be a finite real number or None, got {v!r}")
    return np.array(unit_norm(f), order="C"), 1.0, p


def frame_time(time, last_time: float | None, interval_s: float) -> float:
    """A frame's time: its own, else one interval after the last frame's (0 for the first)."""
    if time is not None:
        return float(time)
    return 0.0 if last_time is None else last_time + interval_s


def frame_heading(xy: tuple[float, float], heading, last_position: np.ndarray | None, last_heading: float) -> float:
    """A frame's heading: its own; without a compass, the direction of motion since the last
    position, and the last heading while standing still (within 1 mm)."""
    if heading is not None:
        return float(heading)
    if last_position is not None:
        lx, ly = last_position.tolist()
        dx, dy = xy[0] - lx, xy[1] - ly  # (p - last, as floats)
        if math.hypot(dx, dy) > 1e-3:
            return math.atan2(dy, dx)
    return last_heading
