"""Parameters of the two memory layers, in one place, with the paper's defaults (SPEC Table 2).

Every parameter lives in a frozen dataclass; `validate()` names the first bad value. Parameters are
saved with every map and every result (`to_dict` / `from_dict`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from topomem.io.untrusted import show

CONTEXT_MODES = ("all", "features", "none")
REPLAY_SCHEDULES = ("recent", "paper", "off")
# which layers the recent schedule's drawn sequences feed (MemoryParams.replay_random_layers)
REPLAY_RANDOM_LAYERS = ("semantic", "both")


# Bounds on the work per mini-batch, so that no configuration can make a run never finish:
# replay feeds at most (batch_size + replay_random) * (replay_depth + 1) inputs per batch.
MAX_REPLAY_DEPTH = 100
MAX_REPLAY_RANDOM = 1000
MAX_BATCH_SIZE = 100_000
# Upper bounds of the integer parameters (a config or map file is untrusted input: 10^9 particles
# must be refused, not allocated); every integer parameter not named here is bounded by MAX_INT_PARAM.
MAX_INT_PARAM = 10**9
INT_BOUNDS = {"n_particles": 100_000, "candidates": 10_000, "local_candidates": 10_000, "lost_candidates": 10_000,
              "closure_iterations": 100, "field_beams": 100_000, "field_headings": 36_000,
              "field_tracking_poses": 100_000, "map_match_beams": 100_000, "a_max": 1_000_000, "threads": 1024,
              "max_labels": 100_000}


MAX_FLOAT_PARAM = 1e6  # every number parameter (metres, seconds, weights) at most this in size


def _check_bounds(obj: Any, cls_name: str) -> None:
    """Every integer field of `obj` at most its bound (INT_BOUNDS, else MAX_INT_PARAM), every
    float field finite and at most MAX_FLOAT_PARAM in size (1e300 metres overflowed a square)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, float) and not (math.isfinite(v) and abs(v) <= MAX_FLOAT_PARAM):
            raise ValueError(f"{cls_name}.{f.name} must be a finite number of size at most {MAX_FLOAT_PARAM:g}")
        if isinstance(v, int) and not isinstance(v, bool):
            top = INT_BOUNDS.get(f.name, MAX_INT_PARAM)
            if v > top:
                raise ValueError(f"{cls_name}.{f.name} must be at most {top}, got {v}")


def _names(keys) -> str:
    """Unknown parameter names for a message: sorted, at most five, each shortened."""
    keys = sorted(keys)
    return "[" + ", ".join(show(k) for k in keys[:5]) + (f", ... ({len(keys)} in all)" if len(keys) > 5 else "") + "]"


def _check_types(obj: Any, cls_name: str) -> None:
    """Strict types: a bool is not a number here ("alpha1": true), a string is not a bool
    ("prune": "no" would be truthy), and an int field takes no float."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if kind == "bool":
            ok = isinstance(v, bool)
            want = "true or false"
        elif kind == "int":
            ok = isinstance(v, int) and not isinstance(v, bool)
            want = "an integer"
        elif kind == "float":
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            want = "a number"
        elif kind == "str":
            ok = isinstance(v, str)
            want = "a string"
        else:
            continue
        if not ok:
            raise ValueError(f"{cls_name}.{f.name} must be {want}, got {type(v).__name__} {show(v)}")


@dataclass(frozen=True)
class LayerParams:
    """One I-RKM layer (SPEC section 1). Units: distances in the layer's input space."""

    alpha1: float = 0.5  # weight of the input distance
    alpha2: float = 0.5  # weight of the context distance
    beta: float = 0.7  # Gamma-memory mix of the previous winner's weight and context
    sigma_i2: float = 1.1  # input bandwidth sigma_i^2 of the SE kernel
    sigma2: float = 1.4  # recursion bandwidth sigma^2; > 1 so the recursion forgets
    rho_a: float = 0.75  # activity threshold for insertion
    rho_r: float = 0.1  # regularity threshold for insertion
    gamma_b: float = 0.2  # learning rate of the winner
    gamma_n: float = 0.001  # learning rate of its neighbours
    tau_b: float = 0.5  # habituation rate of the winner
    tau_n: float = 0.1  # habituation rate of its neighbours
    lam: float = 1.05  # habituation lambda; fixed point of r is 1 - 1/lam
    a_max: int = 100  # edges older than this are removed
    psi: float = 0.001  # SMN: extra rate factor when the winner's label is right (Eq. 16)
    phi_plus: float = 1.0  # label count reward (Eq. 19)
    phi_minus: float = 0.1  # label count penalty for the other labels, clamped at 0
    # EPMN: a labelled input whose winner names another label inserts a node also when its activity
    # is as high as this (below 1: below it); 0: never, as the SPEC (its label test is the SMN's only).
    # Places then end at door lines (docs/model-choices.md, docs/lifelong.md "Labels")
    rho_label: float = 0.0
    r_e: float = 0.001  # Table 2 lists it without a use; kept for the record, unused
    context: str = "features"  # which input dims the Gamma context carries: all, features, none
    prune: bool = True  # Eq. 11 node removal after every mini-batch
    # prune one-frame glitches too: a node inserted for a live input unlike every node (activity
    # < glitch_activity) after which the next live input goes straight back (docs/model-choices.md)
    prune_glitches: bool = True
    glitch_activity: float = 0.05

    def validate(self) -> None:
        _check_types(self, "LayerParams")
        positive = ("sigma_i2", "sigma2", "lam")
        unit = ("alpha1", "alpha2", "beta", "rho_a", "gamma_b", "gamma_n", "tau_b", "tau_n", "psi", "glitch_activity",
                "rho_label")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"LayerParams.{name} must be a positive finite number, got {show(v)}")
        for name in unit + ("rho_r", "phi_plus", "phi_minus", "r_e"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"LayerParams.{name} must be a finite number >= 0, got {show(v)}")
        for name in unit:
            if getattr(self, name) > 1:
                raise ValueError(f"LayerParams.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        if self.lam <= 1:
            raise ValueError(f"LayerParams.lam must be > 1 so that regularity has a fixed point in (0, 1), got {self.lam!r}")
        for name in ("tau_b", "tau_n"):
            if getattr(self, name) * self.lam > 1:
                raise ValueError(f"LayerParams.{name} * lam must be <= 1 or regularity overshoots below its fixed point")
        if not isinstance(self.a_max, int) or self.a_max < 1:
            raise ValueError(f"LayerParams.a_max must be an integer >= 1, got {self.a_max!r}")
        if self.context not in CONTEXT_MODES:
            raise ValueError(f"LayerParams.context must be one of {CONTEXT_MODES}, got {self.context!r}")
        _check_bounds(self, "LayerParams")


@dataclass(frozen=True)
class LocalizerParams:
    """The belief over the robot's pose on the map (topomem.slam.localize), used whenever the input
    position is odometry rather than the recorded pose. Defaults measured (docs/localization.md)."""

    n_particles: int = 256  # pose hypotheses
    candidates: int = 16  # places offered per frame: the best by appearance
    local_candidates: int = 8  # and the places nearest the last estimate
    appearance_kappa: float = 10.0  # appearance likelihood exp(kappa (cos - 1)) against a map
    place_sigma_m: float = 0.3  # how far from a place a hypothesis may be and still see it
    heading_kappa: float = 2.0  # how much a place's viewing direction must agree
    floor: float = 0.3  # likelihood of a hypothesis near no candidate place
    trans_noise: float = 0.1  # motion noise: share of the distance driven
    trans_floor_m: float = 0.005
    rot_noise: float = 0.1  # share of the angle turned
    rot_per_m: float = 0.05  # rad per metre driven
    rot_floor_rad: float = 0.005
    resample_ess: float = 0.5  # resample when the effective sample size falls below this share
    alpha_slow: float = 0.01  # augmented MCL: long-term mean likelihood rate
    alpha_fast: float = 0.2  # short-term rate
    inject_floor: float = 0.02  # share of hypotheses redrawn at the best places every frame
    inject_max: float = 0.5
    inject_lost: float = 0.9  # share redrawn on the first frame of an unknown start
    inject_sigma_m: float = 0.1
    inject_weight: float = 0.5  # an injected hypothesis's weight, relative to the mean, while lost
    inject_weight_tracking: float = 0.01  # and while the belief is localized
    inject_sigma_rad: float = 0.15
    start_sigma_m: float = 0.05
    start_sigma_rad: float = 0.02
    cluster_m: float = 0.5  # the estimate is the mean of the strongest cluster of this radius
    confident: float = 0.6  # share of belief in the cluster for the estimate to count as localized
    # nor while a rival cluster elsewhere holds this share of the strongest one's belief or more
    # (two corridors that look alike: the belief splits, and drift alone tips it past `confident`)
    rival_share: float = 0.5
    update_min_m: float = 0.0  # correct by appearance only after driving this far ...
    update_min_rad: float = 0.0  # ... or turning this much since the last correction (a still robot adds no evidence)
    settle_frames: int = 5  # an unknown start is not localized before this many corrections
    support_min: float = 0.3  # nor while the places near the estimate look less like the images than
    support_rate: float = 0.2  # the best place anywhere (running mean of the ratio of their scores)
    young_frames: int = 30  # mapping: places younger than this are not evidence (they are the odometry)
    search_m: float = 1000.0  # mapping: loops close only with places this near the estimate (measured: the
    # office's heading drift puts lap 2 tens of metres off, so by default the whole building)
    closure_cos: float = 0.97  # mapping: a view this like an old place's recognizes it ...
    closure_frames: int = 3  # ... in this many frames in a row ...
    closure_spacing_m: float = 0.3  # ... whose places lie as far apart as the odometry moved
    closure_base_m: float = 0.5  # and a loop closes only by a jump of at most this ...
    closure_rate: float = 0.15  # ... plus this share of the distance driven since the place was made
    closure_rate_scan: float = 0.02  # (the share where the odometry is scan-matched)
    # a place pins the pose once per passage: the same place pins it again only after the robot has
    # driven this far since (0: every frame of the streak pins it, dragging the pose while it moves;
    # measured: docs/lifelong.md)
    repin_m: float = 1.0
    loop_closure: bool = True  # mapping from odometry: optimize the places' pose graph at loop closures
    closure_m: float = 0.3  # a new link that contradicts the stored positions by more closes a loop
    closure_iterations: int = 2  # iSAM2 updates at a closure
    link_sigma_m: float = 0.05  # between-factor noise of a driven link: base ...
    link_sigma_per_m: float = 0.05  # ... plus this per metre driven
    link_sigma_rad: float = 0.03
    link_sigma_rad_per_m: float = 0.03
    scan_odometry: bool = True  # correct the wheel odometry by laser scan matching where frames have scans
    laser_fov_deg: float = 180.0  # the scan's field of view (beams evenly spaced from -fov/2)
    laser_max_range_m: float = 10.0  # returns at or beyond this are no returns
    scan_keyframe_m: float = 0.4  # scan matching: the keyframe moves on after this distance ...
    scan_keyframe_rad: float = 0.2  # ... or this turn
    scan_revisit: bool = True  # back on ground covered long ago, match the keyframe banked there (takes out the drift)
    laser_field: bool = True  # the memory keeps the laser's hits as a grid; the belief weighs hypotheses by it
    field_res_m: float = 0.05  # the grid's cells
    field_max_m: float = 0.5  # an end point this far or farther from every hit counts as this far
    field_sigma_m: float = 0.05  # how near a hit an end point must fall to agree with the map
    field_rand: float = 0.05  # share of a beam's likelihood that does not depend on the map (what it never saw)
    field_weight: float = 5.0  # the scan's weight in the belief, in independent beams (0: the camera alone)
    field_beams: int = 24  # beams of the scan used per frame
    field_headings: int = 72  # injection: headings tried at each candidate place, weighed by the laser's fit
    field_tracking_poses: int = 64  # (of which this many, drawn at random, while the belief tracks)
    field_jitter_m: float = 0.03  # and the spread of the injected hypotheses around the poses drawn
    field_jitter_rad: float = 0.02
    field_fit_m: float = 0.08  # localized only while the scan's end points fall this near the map's hits (RMS, running mean)
    field_fit_share: float = 1.0  # (the RMS over the nearest this share of them: what the map never saw is not a misfit)
    field_lost_m: float = 0.16  # and lost again (hypotheses redrawn as after an unknown start) beyond this
    # mapping: correct the pose by matching the scan against old laser hits (a corridor driven back
    # the other way). Gated by the three settings after map_match_step_rad: Freiburg seq3's map ATE
    # 0.206 m off, 0.122 m on; the office's 20 lifelong laps stay bounded (docs/localization.md)
    map_match: bool = True
    map_match_age: int = 150  # hits at least this many frames old (the current stretch is the odometry itself)
    map_match_beams: int = 45  # beams used
    map_match_weight: float = 5.0  # the scan's weight against the prior, in independent beams
    map_match_rand: float = 0.2  # a beam that sees what the old hits never did (robust)
    map_match_prior_m: float = 0.1  # prior on the correction: no correction, give or take this
    map_match_prior_rad: float = 0.03
    map_match_overlap: float = 0.5  # and only where this share of the scan falls on old hits
    map_match_step_m: float = 0.02  # at most this correction a frame ...
    map_match_step_rad: float = 0.005  # ... and this turn
    # and only against hits laid while the robot faced at least this far the other way (rad, 0:
    # any; headings in 8 sectors of 45 degrees: pi/2 takes the sectors two or more away)
    map_match_turn_rad: float = 1.5707963267948966
    # and only where the scan odometry's bank offers no keyframe of this ground driven this way
    # (there its revisits re-anchor the odometry: matching too fought them)
    map_match_unanchored: bool = True
    # a scan-odometry revisit puts the map pose where it stood to the odometry when its keyframe
    # was banked (the old hits' corrections and snaps made since were made elsewhere)
    map_match_rebase: bool = True
    track: bool = True  # the estimate may not jump off its odometry track until the jump has held
    track_m: float = 0.7  # (a jump: further than this from the track)
    track_rad: float = 0.6  # (or turned further than this)
    track_frames: int = 80  # (held: this many localized frames, each near the last moved by the odometry)
    track_first_frames: int = 30  # (and the first track: a lock held this many)
    track_contra_m: float = 0.2  # a jump is taken sooner where the laser's fit at the track (RMS, running mean) is worse than this ...
    track_contra_frames: int = 20  # ... on this many of its localized frames (and the map has a place within track_m of the track)
    lost_candidates: int = 32  # while lost (an unknown start), this many random places join the candidates
    scan_motion_scale: float = 0.5  # the belief's motion noise for a scan-matched increment, times the wheels'
    # camera only (a frame without a scan): the estimate counts as localized only while the places
    # around it look more like the images than any place further than distinct_m from it does (the
    # running mean, at distinct_rate, of the log of their best scores' ratio, at least distinct_min:
    # an aliased view, or a blind camera, is no evidence of where the robot is) ...
    distinct_m: float = 1.0
    distinct_min: float = 0.3
    distinct_rate: float = 0.1
    # ... and only once those tests have held for hold_frames frames in a row, at an estimate that
    # moved as the odometry did (within track_m and track_rad of the last one moved by it)
    hold_frames: int = 10
    camera_checks: bool = True  # (False: without these tests, as with a laser)
    # camera only, while the track guard holds the track against a belief gone elsewhere: this share
    # of the hypotheses is redrawn around the track at the mean weight every frame, so that the belief
    # can come back to it where the views there are recognized again (0: none)
    track_keep: float = 0.2
    # maps of at least this many places (-1: none) offer a tracking belief the places within
    # index_radius_m of its hypotheses (a spatial index over the places), not every place: the
    # appearance of those only, and every global_every-th corrected frame the best-looking places
    # anywhere too (a wrong lock can still be left for a place far away); docs/scale.md
    index_min_places: int = 5000
    index_radius_m: float = 1.5
    global_every: int = 10

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v, d = getattr(self, f.name), f.default
            if isinstance(d, bool):
                if not isinstance(v, bool):
                    raise ValueError(f"LocalizerParams.{f.name} must be true or false, got {show(v)}")
            elif isinstance(d, int):
                if f.name == "index_min_places" and v == -1 and not isinstance(v, bool):
                    continue
                low = 1 if f.name in ("n_particles", "candidates", "closure_iterations", "global_every", "field_beams", "field_headings", "field_tracking_poses",
                                         "map_match_beams", "track_contra_frames") else 0
                if isinstance(v, bool) or not isinstance(v, int) or v < low:
                    raise ValueError(f"LocalizerParams.{f.name} must be an integer >= {low}, got {show(v)}")
                if v > INT_BOUNDS.get(f.name, MAX_INT_PARAM):
                    raise ValueError(f"LocalizerParams.{f.name} must be at most {INT_BOUNDS.get(f.name, MAX_INT_PARAM)}, got {v}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"LocalizerParams.{f.name} must be a finite number >= 0, got {show(v)}")
            elif isinstance(v, float) and not abs(v) <= MAX_FLOAT_PARAM:
                raise ValueError(f"LocalizerParams.{f.name} must be a finite number of size at most {MAX_FLOAT_PARAM:g}")
        if not 0 < self.laser_fov_deg <= 360:
            raise ValueError(f"LocalizerParams.laser_fov_deg must be in (0, 360], got {self.laser_fov_deg!r}")
        for name in ("laser_max_range_m", "scan_keyframe_m", "scan_keyframe_rad"):
            if getattr(self, name) <= 0:
                raise ValueError(f"LocalizerParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("place_sigma_m", "cluster_m", "search_m", "link_sigma_m", "link_sigma_rad", "field_res_m",
                     "field_max_m", "field_sigma_m", "map_match_prior_m", "map_match_prior_rad",
                     "map_match_step_m", "map_match_step_rad", "track_contra_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"LocalizerParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("track_keep", "distinct_rate", "support_min", "support_rate", "resample_ess", "alpha_slow", "alpha_fast", "inject_floor", "inject_max", "inject_lost", "confident",
                     "rival_share",
                     "field_rand", "map_match_rand", "map_match_overlap", "field_fit_share"):
            if getattr(self, name) > 1:
                raise ValueError(f"LocalizerParams.{name} must lie in [0, 1], got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ForgetParams:
    """Forgetting places that no longer exist (docs/lifelong.md). Off by default, so that a single
    pass learns exactly as before; `topomem lifelong` turns it on.

    A place is *expected* on a frame when it is the place nearest the robot's confident pose and
    lies within `radius_m` of it. A passage is a run of frames on which the same place is expected;
    a passage that ends without that place winning a frame is a miss, a win clears the misses,
    and a place with `misses` misses in a row is removed. Places the robot never comes near are
    never expected, so a region not visited lately is never forgotten. When the robot meets a wall
    `range_m` ahead where the map may have a way (`Memory.blocked_ahead`), every edge and driven
    link whose straight line crosses the wall's face (`contact_width_m` to either side) is marked
    blocked, and the places standing where nothing can stand now (from `wall_band_m` before the
    wall's face to `wall_depth_m` + `wall_band_m` beyond it: in the wall, or too near its far
    side; within `contact_width_m` to either side) are removed. Places further beyond the wall are
    left alone: the robot cannot see them."""

    enabled: bool = False
    radius_m: float = 0.3
    misses: int = 3
    confidence: float = 0.5  # the pose estimate's confidence needed to expect anything
    # misses a place takes when a frame it would have won names another label and a new place is
    # made instead (the EPMN's label test, LayerParams.rho_label); a win clears them as any miss.
    # 3 (= misses): a contradiction removes it at once; 2 grew the unchanged office's map by 8 % from
    # lap 3 to 11 at noise 1 (docs/lifelong.md). A place a contradiction removes hands its edges,
    # driven links and temporal counts to the place made for the frame (`Memory._hand_over`)
    contradiction_misses: int = 3
    range_m: float = 0.35  # the wall's distance when the caller does not measure it
    wall_band_m: float = 0.2  # about the robot's radius: no place stands nearer a wall than this
    # walls are taken to be at most this thick (the laser sees only the face): a place up to
    # wall_depth_m + wall_band_m beyond the face stands in the wall or too near its far side
    wall_depth_m: float = 0.2
    contact_width_m: float = 0.6  # a laser sees the wall ahead over about +-60 degrees

    def validate(self) -> None:
        _check_types(self, "ForgetParams")
        _check_bounds(self, "ForgetParams")
        for name in ("radius_m", "range_m", "wall_band_m", "contact_width_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ForgetParams.{name} must be a finite number > 0 metres, got {show(v)}")
        if not (math.isfinite(self.wall_depth_m) and self.wall_depth_m >= 0):
            raise ValueError(f"ForgetParams.wall_depth_m must be a finite number >= 0 metres, got {self.wall_depth_m!r}")
        if self.misses < 1:
            raise ValueError(f"ForgetParams.misses must be an integer >= 1, got {self.misses!r}")
        if self.contradiction_misses < 0:
            raise ValueError(f"ForgetParams.contradiction_misses must be an integer >= 0, got {self.contradiction_misses!r}")
        if not (math.isfinite(self.confidence) and 0 <= self.confidence <= 1):
            raise ValueError(f"ForgetParams.confidence must lie in [0, 1], got {self.confidence!r}")


# Measured defaults (docs/model-choices.md). Table 2 needs 4 wins before a node may spawn another,
# too slow for 0.1 m at 5 cm per frame; sigma2 = 1.4 makes even a perfect map insert forever once
# frames lie further apart than about l_p, because the recursion remembers the previous mismatch.
EPISODIC_DEFAULTS = dict(rho_a=0.7, rho_r=0.3, tau_b=0.9, sigma2=5.0, context="none")
SEMANTIC_DEFAULTS = dict(rho_r=0.3, tau_b=0.9, sigma2=5.0, context="none")


@dataclass(frozen=True)
class MemoryParams:
    """Both layers and how frames are encoded and replayed (SPEC sections 2 and 3)."""

    episodic: LayerParams = field(default_factory=lambda: LayerParams(**EPISODIC_DEFAULTS))
    semantic: LayerParams = field(default_factory=lambda: LayerParams(**SEMANTIC_DEFAULTS))
    position_scale_m: float = 0.15  # l_p: metres of position offset that cost one unit of distance
    batch_size: int = 10  # frames per mini-batch (replay and pruning after each)
    replay: str = "recent"  # recent: bounded, from the last batch's winners; paper: every node; off
    replay_depth: int = 3  # K: steps after the start node
    replay_random: int = 10  # recent schedule: extra start nodes drawn with the seeded RNG (measured)
    # steps after each drawn start (-1: replay_depth, as the recent starts)
    replay_random_depth: int = -1
    # what the drawn sequences feed: "semantic", the SMN alone, each node's weight and label (what
    # the EPMN passes on: a replayed weight wins at its own node); "both", through the EPMN's
    # learning too (SPEC 2; maps saved before this parameter load with it). The recent starts always
    # feed both layers.
    # (measured on the five shared COLD runs: the commit history holds the tables)
    replay_random_layers: str = "semantic"
    replay_semantic_insertion: bool = True  # replay may add regions to the SMN (label-gated; measured)
    frame_interval_s: float = 0.2  # assumed time between frames when observe() gets no time
    localizer: LocalizerParams = field(default_factory=LocalizerParams)
    # Replay inputs per observe: 0 spreads what a mini-batch owes evenly over the next mini-batch;
    # k > 0 caps it at k (whole sequences, at least one); -1 replays all of it on the frame that
    # ends the mini-batch (the schedule of topomem 0.1). Whatever is left is done by replay().
    replay_budget: int = 0
    # BLAS threads the memory may use outside its compiled step; 0: TOPOMEM_THREADS, else 1
    threads: int = 0
    # distinct labels a memory keeps at most (each adds a column of counts to both layers); a frame
    # with a new label beyond it is refused with a ValueError (docs/robustness.md)
    max_labels: int = 1000
    forget: ForgetParams = field(default_factory=ForgetParams)
    # Estimate.label is the winning place's own label when its count leads the next label's by at
    # least this share of it, else the region's (docs/lifelong.md; 0: the place's whenever it has one, 1: only
    # where its frames were unanimous)
    label_margin: float = 0.8

    @classmethod
    def paper(cls) -> "MemoryParams":
        """Table 2 as written, context over the whole input, replay from every node."""
        return cls(
            episodic=LayerParams(context="all", prune_glitches=False),
            semantic=LayerParams(context="all", prune_glitches=False),
            position_scale_m=0.2,
            replay="paper",
            replay_semantic_insertion=False,
        )

    def validate(self) -> None:
        _check_types(self, "MemoryParams")
        for name in ("episodic", "semantic"):
            if not isinstance(getattr(self, name), LayerParams):
                raise ValueError(f"MemoryParams.{name} must be a LayerParams, got {type(getattr(self, name)).__name__}")
        self.episodic.validate()
        self.semantic.validate()
        self.localizer.validate()
        if not isinstance(self.forget, ForgetParams):
            raise ValueError(f"MemoryParams.forget must be a ForgetParams, got {type(self.forget).__name__}")
        self.forget.validate()
        if not (math.isfinite(self.position_scale_m) and self.position_scale_m > 0):
            raise ValueError(f"MemoryParams.position_scale_m must be > 0 metres, got {self.position_scale_m!r}")
        if not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise ValueError(f"MemoryParams.batch_size must be an integer >= 1, got {self.batch_size!r}")
        if self.replay not in REPLAY_SCHEDULES:
            raise ValueError(f"MemoryParams.replay must be one of {REPLAY_SCHEDULES}, got {self.replay!r}")
        for name in ("replay_depth", "replay_random"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"MemoryParams.{name} must be an integer >= 0, got {show(v)}")
        if isinstance(self.replay_random_depth, bool) or not isinstance(self.replay_random_depth, int) \
                or not -1 <= self.replay_random_depth <= MAX_REPLAY_DEPTH:
            raise ValueError(f"MemoryParams.replay_random_depth must be an integer in [-1, {MAX_REPLAY_DEPTH}] "
                             f"(-1: replay_depth), got {self.replay_random_depth!r}")
        if self.replay_random_layers not in REPLAY_RANDOM_LAYERS:
            raise ValueError(f"MemoryParams.replay_random_layers must be one of {REPLAY_RANDOM_LAYERS}, "
                             f"got {self.replay_random_layers!r}")
        if self.replay_depth > MAX_REPLAY_DEPTH:
            raise ValueError(f"MemoryParams.replay_depth must be <= {MAX_REPLAY_DEPTH} steps, got {self.replay_depth!r}")
        if self.replay_random > MAX_REPLAY_RANDOM:
            raise ValueError(f"MemoryParams.replay_random must be <= {MAX_REPLAY_RANDOM}, got {self.replay_random!r}")
        if self.batch_size > MAX_BATCH_SIZE:
            raise ValueError(f"MemoryParams.batch_size must be <= {MAX_BATCH_SIZE}, got {self.batch_size!r}")
        if not isinstance(self.replay_budget, int) or isinstance(self.replay_budget, bool) or self.replay_budget < -1:
            raise ValueError(f"MemoryParams.replay_budget must be an integer >= -1, got {self.replay_budget!r}")
        if not isinstance(self.threads, int) or isinstance(self.threads, bool) or self.threads < 0:
            raise ValueError(f"MemoryParams.threads must be an integer >= 0 (0: TOPOMEM_THREADS, else 1), got {self.threads!r}")
        if not (math.isfinite(self.label_margin) and 0 <= self.label_margin <= 1):
            raise ValueError(f"MemoryParams.label_margin must lie in [0, 1], got {self.label_margin!r}")
        if not (math.isfinite(self.frame_interval_s) and self.frame_interval_s > 0):
            raise ValueError(f"MemoryParams.frame_interval_s must be > 0 seconds, got {self.frame_interval_s!r}")
        if self.max_labels < 1:
            raise ValueError(f"MemoryParams.max_labels must be an integer >= 1, got {self.max_labels!r}")
        _check_bounds(self, "MemoryParams")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MemoryParams":
        if not isinstance(d, dict):
            raise ValueError(f"memory parameters must be a mapping of names to values, got {type(d).__name__}")
        d = dict(d)
        for sub in [d] + [d[k] for k in ("episodic", "semantic", "localizer", "forget") if isinstance(d.get(k), dict)]:
            if not all(isinstance(k, str) for k in sub):
                raise ValueError("memory parameter names must be text (a key of another type was given)")
        if "localizer" in d and not isinstance(d["localizer"], dict):
            raise ValueError(f"localizer parameters must be a mapping, got {type(d['localizer']).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown memory parameter(s): {_names(unknown)}")
        layer_fields = {f.name for f in dataclasses.fields(LayerParams)}
        for key in ("episodic", "semantic"):
            if key in d:
                if not isinstance(d[key], dict):
                    raise ValueError(f"{key} layer parameters must be a mapping, got {type(d[key]).__name__}")
                sub = dict(d[key])
                bad = set(sub) - layer_fields
                if bad:
                    raise ValueError(f"unknown {key} layer parameter(s): {_names(bad)}")
                base = getattr(cls(), key)
                d[key] = dataclasses.replace(base, **sub)
        if "localizer" in d:
            sub = dict(d["localizer"])
            bad = set(sub) - {f.name for f in dataclasses.fields(LocalizerParams)}
            if bad:
                raise ValueError(f"unknown localizer parameter(s): {_names(bad)}")
            d["localizer"] = LocalizerParams(**sub)
        if "forget" in d:
            if not isinstance(d["forget"], dict):
                raise ValueError(f"forget parameters must be a mapping, got {type(d['forget']).__name__}")
            sub = dict(d["forget"])
            bad = set(sub) - {f.name for f in dataclasses.fields(ForgetParams)}
            if bad:
                raise ValueError(f"unknown forget parameter(s): {_names(bad)}")
            d["forget"] = ForgetParams(**sub)
        return cls(**d)
