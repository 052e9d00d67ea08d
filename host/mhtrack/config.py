"""Configuration: one TOML file, one section per module, loaded into frozen typed objects.

Defaults are the thesis's (§3.5, §4.6) where it gives one. Every key is declared once here with its
type, its range or choices and a one-line description; ``configs/default.toml`` documents the same
keys, and a test checks that the two agree. Unknown keys, wrong types and out-of-range values
raise :class:`ConfigError`, one line per problem, naming the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import reprlib
import sys
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path


class ConfigError(ValueError):
    """An invalid configuration; ``problems`` holds one message per invalid key."""

    def __init__(self, problems: list[str], source: str = "config"):
        self.problems = problems
        if len(problems) == 1:
            text = f"{source}: {problems[0]}"
        else:
            text = f"{source}: {len(problems)} problems:\n  " + "\n  ".join(problems)
        super().__init__(text)


def opt(default, doc: str, *, lo=None, hi=None, lo_open=False, choices=None, length=None, empty_ok=False,
        toml_key=None):
    """Declare a config key: its default, description and allowed values (``empty_ok``: a list of
    ``length`` values may also be empty)."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices,
            "length": length, "empty_ok": empty_ok, "toml_key": toml_key}
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class DeviceConfig:
    name: str = opt("auto", "OpenCL device: 'auto' (a GPU, else PoCL's CPU device) or a substring of "
                    "'<platform> / <device>'; the MHTRACK_DEVICE variable overrides it")
    model_storage: str = opt("auto", "precision of the background model on the device; auto = float32 "
                             "(float16 halves its memory traffic but cannot hold the small mean steps "
                             "of a slow learning rate)", choices=("auto", "float32", "float16"))


@dataclass(frozen=True)
class CamerasConfig:
    calibration: str = opt("", "folder of OpenCV FileStorage calibrations; empty = <input>/calibration")
    names: tuple[str, ...] = opt((), "cameras to use by name; empty = every calibrated camera (each must have frames)")


# a floor coordinate (m) at most this far from the origin: 10 km takes in any building's frame, and
# the tracking area's 100 000 m² (mhtrack.rig) lies well inside
FLOOR_M = 10_000.0
# a MOG2 variance (squared grey levels) at most the square of the 0..255 range: no mode has more,
# and it stays below float16's largest, 65504, as [device] model_storage = "float16" keeps it
VARIANCE_MAX = 255.0 ** 2


@dataclass(frozen=True)
class AreasConfig:
    tracking_area: tuple[float, ...] = opt((), "xmin, ymin, xmax, ymax of the tracking area on the floor (m); "
                                           "a target leaving it is dropped; empty = the input's room "
                                           "(scenario.toml), else the floor that two cameras see",
                                           length=4, empty_ok=True, lo=-FLOOR_M, hi=FLOOR_M)
    detection_area: tuple[float, ...] = opt((), "xmin, ymin, xmax, ymax of the floor area scanned for new "
                                            "targets (m), inside the tracking area; empty = the tracking area "
                                            "less 0.25 m on every side, so that a person registered at the "
                                            "edge is not dropped again at once", length=4, empty_ok=True,
                                            lo=-FLOOR_M, hi=FLOOR_M)


@dataclass(frozen=True)
class BackgroundConfig:
    modes: int = opt(5, "Gaussian modes per pixel, K (MOG2's nmixtures)", lo=1, hi=8)
    # at most 1e5: the automatic rate 1/history times a one-level difference still moves a float32 mean
    # near 255 (half its ulp is 7.6e-6)
    history: int = opt(500, "frames of history; the automatic learning rate is 1/min(2 * frame, history) "
                       "(as OpenCV's MOG2)", lo=1, hi=100_000)
    learning_rate: float = opt(0.002, "learning rate alpha; 0 = OpenCV's automatic 1/min(2 n, history), "
                               "which learns people who walk in during the first minutes into the background",
                               lo=0.0, hi=1.0)
    # the squared distances are in variances: 1000 is 31 standard deviations, far past camera noise
    var_threshold: float = opt(16.0, "squared Mahalanobis distance for foreground (MOG2's varThreshold)",
                               lo=0.0, lo_open=True, hi=1000.0)
    var_threshold_gen: float = opt(9.0, "squared distance to match an existing mode (MOG2's "
                                   "varThresholdGen)", lo=0.0, lo_open=True, hi=1000.0)
    var_init: float = opt(15.0, "initial variance of a new mode", lo=0.0, lo_open=True, hi=VARIANCE_MAX)
    var_min: float = opt(4.0, "lower bound of a mode's variance", lo=0.0, lo_open=True, hi=VARIANCE_MAX)
    var_max: float = opt(75.0, "upper bound of a mode's variance", lo=0.0, lo_open=True, hi=VARIANCE_MAX)
    background_ratio: float = opt(0.9, "weight fraction of the modes that form the background",
                                  lo=0.0, hi=1.0, lo_open=True)
    complexity_reduction: float = opt(0.05, "complexity reduction prior c_T (Zivkovic)", lo=0.0, hi=1.0)
    detect_shadows: bool = opt(True, "classify shadows (they count as background for occupancy)")
    shadow_threshold: float = opt(0.5, "shadow darkening threshold tau", lo=0.0, hi=1.0, lo_open=True)
    hs_bins: tuple[int, ...] = opt((10, 10), "H and S bins of the colour histograms", length=2, lo=1, hi=64)
    freeze_under_targets: bool = opt(True, "do not learn the model inside the tracked targets' regions (from the "
                                     "previous frame set's estimates), so that a person who stands still is "
                                     "not absorbed into the background")
    freeze_margin_px: int = opt(8, "the frozen regions are the targets' projected boxes enlarged by this "
                                "many pixels on every side", lo=0, hi=1000)
    empty_room_at_start: bool = opt(True, "start the model from the empty room: where most cameras see a "
                                    "floor or wall point in one colour and a person stands before it in "
                                    "another view, that view's first background takes the colour the "
                                    "others see (people present at the start are then foreground)")


@dataclass(frozen=True)
class FlowConfig:
    enabled: bool = opt(True, "compute TV-L1 optical flow for the flow modality")
    preset: str = opt("realtime", "parameter preset: 'opencv' (OpenCV DualTVL1's defaults), 'realtime' "
                      "(for tracking) or 'custom' (tau ... median_filter below, as given); image_scale "
                      "applies to all three", choices=("realtime", "opencv", "custom"))
    image_scale: float = opt(0.5, "flow is computed on the grey images resampled by this factor; the "
                             "flow is in pixels of that scale", lo=0.0, hi=1.0, lo_open=True)
    tau: float = opt(0.25, "time step of the primal-dual scheme (custom preset)", lo=0.0, hi=0.25,
                     lo_open=True)
    # lambda and theta up to some 700 and 30 times OpenCV's defaults, far past any useful flow
    lambda_: float = opt(0.15, "weight of the data term, lambda, for grey levels 0..255 (custom preset)",
                         lo=0.0, lo_open=True, hi=100.0, toml_key="lambda")
    theta: float = opt(0.3, "coupling of u and v, theta (custom preset)", lo=0.0, lo_open=True, hi=10.0)
    scales: int = opt(5, "pyramid levels; fewer where a level would fall under 16 px (custom preset)",
                      lo=1, hi=16)
    scale_step: float = opt(0.8, "size ratio between pyramid levels (custom preset)", lo=0.1, hi=0.99)
    warps: int = opt(5, "warps of the second image per pyramid level (custom preset)", lo=1, hi=50)
    epsilon: float = opt(0.01, "a warp stops once the mean squared flow update per pixel is at most "
                         "epsilon^2 (custom preset)", lo=0.0, lo_open=True, hi=10.0)  # 10 px: no warp goes on
    inner_iterations: int = opt(30, "primal-dual iterations after each median filtering, at most "
                                "(OpenCV's innerIterations; custom preset)", lo=1, hi=1000)
    outer_iterations: int = opt(10, "median filterings per warp, each followed by inner_iterations "
                                "(OpenCV's outerIterations; custom preset)", lo=1, hi=100)
    median_filter: int = opt(5, "median filter size on the flow; 1 = off (custom preset)", choices=(1, 3, 5))


@dataclass(frozen=True)
class DetectorConfig:
    enabled: bool = opt(True, "scan the floor for new targets")
    occupancy_threshold: float = opt(0.4, "foreground fraction of the box's projected silhouette that marks "
                                     "a candidate (a map peak or a scanned cell) in every view that sees it "
                                     "whole (the thesis's 0.7 is for its "
                                     "box regions; people with arms and legs fill about half of the silhouette)",
                                     lo=0.0, hi=1.0, lo_open=True)
    grid_step: float = opt(0.1, "spacing of the floor scan (m)", lo=0.01, hi=1.0)
    occupancy_map: bool = opt(True, "true: candidates are the peaks of the probabilistic occupancy map (POM), "
                              "which explains all views' foreground at once with tracked people held "
                              "occupied, a box within 0.2 m of each peak filled to occupancy_threshold in "
                              "min_views views; "
                              "false: the thesis's floor scan, every cell whose box passes "
                              "occupancy_threshold (where view cones cross, phantoms pass that)")
    exclusion_radius: float = opt(0.5, "cells closer than this to a target are not scanned for bodies, only for "
                                  "heads (contact_radius) (m)", lo=0.0, hi=5.0)  # as tracker.penalty_distance
    min_views: int = opt(3, "views that must see a candidate's whole box, its occupancy passing in each, "
                         "where the rig has that many views of the floor point; where it has fewer, all it "
                         "has, at least 2 (registration then needs the tracker's min_views clean views)",
                         lo=1, hi=64)
    edge_margin: float = opt(0.1, "the scan reaches this far beyond the detection area, towards the tracking "
                             "area's edges; a person found there, at the edge of the views and of the people "
                             "walking in behind them, is registered only with one clean view more than "
                             "tracker.min_views (m); 0 = off", lo=0.0, hi=5.0)
    confirm_frames: int = opt(3, "consecutive frames a detection must persist before registration", lo=1, hi=250)
    clean_overlap: float = opt(0.3, "largest share of a box's region in a view that the regions of the tracked "
                               "targets may cover, in front of it or behind, for the view to be clean: a new "
                               "target registers from clean views only, and appearance models come from clean "
                               "views (a phantom where view cones cross is covered in every view)",
                               lo=0.0, hi=1.0)
    contact_radius: float = opt(0.35, "a person standing closer than exclusion_radius to a tracked one (a group "
                                "in contact) is looked for by the head boxes (tracker.head_box): at this distance "
                                "or more from every target; 0 = off", lo=0.0, hi=5.0)
    head_threshold: float = opt(0.4, "foreground fraction of the head box, in every view that sees it whole, "
                                "that marks a person in contact with a tracked one; at registration also of the "
                                "part of it that the tracked people's silhouettes leave uncovered",
                                lo=0.0, hi=1.0, lo_open=True)
    head_clear: float = opt(0.7, "largest share of such a candidate's head box that the tracked targets' "
                            "silhouettes (their boxes' strips) may cover in a view for the view to show a head "
                            "of its own, the rest filled at least head_threshold; it needs tracker.min_views "
                            "such views (where a group's heads leave a gap, the head box is filled by the "
                            "people around it in every view, and what they leave of it is floor)",
                            lo=0.0, hi=1.0)


@dataclass(frozen=True)
class TrackerConfig:
    particle_budget: int = opt(2000, "global particle count N_p shared evenly by all targets (Eq. 3.7)",
                               lo=1, hi=1_000_000)
    motion_model: str = opt("cwna", "motion model of the particle filters", choices=("brownian", "cwna"))
    position_noise: float = opt(0.03, "Brownian position noise per frame, standard deviation (m)",
                                lo=0.0, lo_open=True, hi=1.0)
    acceleration_noise: float = opt(6.0, "CWNA acceleration noise, standard deviation (m/s^2)",
                                    lo=0.0, lo_open=True, hi=100.0)
    adapt_to_speed: float = opt(0.5, "extra position noise per frame as a fraction of the distance the "
                                "target moves in a frame (speed x dt); 0 = off", lo=0.0, hi=10.0)
    # lambda and F at least 1e-6: smaller ones (a denormal such as 5e-324) overflow the residual
    # sum_m d_m^2 / lambda and d_min / F to inf, and the likelihood to NaN
    likelihood_lambda: float = opt(0.05, "lambda of the likelihood exp(-sum_m d_m^2 / lambda) (Eq. 3.13)",
                                   lo=1e-6, hi=100.0)
    penalty: str = opt("linear", "proximity penalty against other targets (Eq. 3.14-3.15)",
                       choices=("none", "hard", "linear"))
    penalty_distance: float = opt(0.35, "hypotheses closer than D_h to another target are penalised (m)",
                                  lo=0.0, hi=5.0)
    penalty_factor: float = opt(0.35, "F of the linear penalty H = d_min / F", lo=1e-6, hi=100.0)
    smoothing: float = opt(0.5, "exponential smoothing of the estimate; 0 = none, towards 1 = heavy",
                           lo=0.0, hi=1.0)
    box_size: tuple[float, ...] = opt((0.2, 0.3, 1.8), "target box: width (x), depth (y), height (z) (m)",
                                      length=3, lo=0.01, hi=3.0)  # a person's, not a room's
    min_views: int = opt(2, "views a target must be visible in to be updated; fewer and it coasts", lo=1, hi=64)
    claimed_pixels: bool = opt(True, "a hypothesis's pixels that the occlusion raster gives to another target "
                               "are left out of its colour histogram; where that target is in front they "
                               "are left out of its region, else (and always for a look-alike) they count "
                               "as background (keeps look-alike targets apart)")
    lookalike_distance: float = opt(0.35, "two targets whose appearance models differ by less than this "
                                    "(mean Bhattacharyya distance over the views where both have one) look "
                                    "alike: each one's pixels count as background for the other's hypotheses "
                                    "in front of it too", lo=0.0, hi=1.0)
    lookalike_penalty_distance: float = opt(0.6, "hypotheses closer than this to a target that looks like their "
                                            "own are weighted by their distance to it over this, on top of the "
                                            "proximity penalty (m); 0 = off", lo=0.0, hi=5.0)
    lookalike_pair_radius: float = opt(1.0, "a target with exactly one look-alike closer than this (a pair of "
                                       "twins, not a group dressed alike) counts the look-alike's pixels as "
                                       "background only beyond the share they take of its own predicted region, "
                                       "and weighs its head box with pair_head_lambda (m); 0 = never", lo=0.0,
                                       hi=5.0)
    head_box: tuple[float, ...] = opt((0.16, 0.16, 0.12), "the head box above each hypothesis: width (x), depth "
                                      "(y), height (z) (m)", length=3, lo=0.01, hi=1.0)
    head_bottom: float = opt(1.53, "height of the head box's bottom above the floor (m): the heads of people "
                             "1.65-1.85 m tall fill it, the shoulders below it are wider than the heads",
                             lo=0.0, hi=3.0)  # as box_size's height
    head_lambda: float = opt(0.3, "lambda of the head term exp(-sum_m (1 - f_m)^2 / lambda) that weights each "
                             "hypothesis by the foreground fraction f_m of its head box in its views: from "
                             "ceiling cameras the heads of a group in contact stand apart where their bodies "
                             "merge; 0 = off", lo=0.0, hi=100.0)  # as likelihood_lambda
    pair_head_lambda: float = opt(0.12, "lambda of the head term for a target with exactly one look-alike "
                                  "closer than lookalike_pair_radius: nothing in the colour tells twins apart, "
                                  "their heads stand apart (a group dressed alike keeps head_lambda: in contact "
                                  "a head box takes in the neighbours' heads)", lo=0.0, lo_open=True, hi=100.0)
    loss_distance: float = opt(0.8, "fused distance above which the evidence counts as missing",
                               lo=0.0, lo_open=True, hi=10.0)
    loss_frames: int = opt(25, "frames of missing evidence after which a target is declared lost", lo=1,
                           hi=100_000)
    vanish_distance: float = opt(0.85, "fused distance at or above which the target's region holds nothing of "
                                 "it in any view it is seen in (the person is gone; a tracked person scores "
                                 "below 0.8 on the thesis scenarios)", lo=0.0, lo_open=True,
                                 hi=10.0)  # as loss_distance
    vanish_frames: int = opt(2, "frames at vanish_distance after which a target is declared lost (sooner "
                             "than loss_frames: its estimate would walk on at its last velocity)", lo=1,
                             hi=100_000)  # as loss_frames
    pixel_stride: int = opt(2, "pixel subsampling of the region histograms (1 = every pixel)", lo=1, hi=16)
    flow_direction_bins: int = opt(8, "bins of the flow-direction histogram (Eq. 3.11)", lo=2, hi=64)
    flow_min_magnitude_px: float = opt(0.3, "flow vectors shorter than this are ignored (pixels/frame)",
                                       lo=0.0, hi=100.0)


@dataclass(frozen=True)
class OcclusionConfig:
    visibility_threshold: float = opt(0.5, "visible fraction of a target's region for a view to count (the "
                                      "thesis's 0.7, lowered as §3.5.4 advises where many people share a small "
                                      "area; the pixels of the targets in front are left out: "
                                      "tracker.claimed_pixels)", lo=0.0, hi=1.0)
    downscale: int = opt(4, "the label raster is this many times smaller than the image", lo=1, hi=32)


@dataclass(frozen=True)
class FusionRule:
    colour: str = opt("good", "colour usability class")
    flow: str = opt("good", "flow usability class")
    w_colour: float = opt(1.0, "weight of the colour distance", lo=0.0, hi=1.0)
    w_flow: float = opt(0.0, "weight of the flow distance", lo=0.0, hi=1.0)


_BINARY_RULES = (FusionRule("bad", "bad", 0.0, 0.0), FusionRule("bad", "good", 0.0, 1.0),
                 FusionRule("good", "bad", 1.0, 0.0), FusionRule("good", "good", 0.8, 0.2))
# The thesis's table of §4.6.3; its (good, ok) row reads 0.9 / 1.0, which does not sum to one as the
# text requires: 0.9 / 0.1 is used.
_TERNARY_RULES = (FusionRule("bad", "bad", 0.0, 0.0), FusionRule("bad", "ok", 0.4, 0.6),
                  FusionRule("bad", "good", 0.5, 0.5), FusionRule("ok", "bad", 1.0, 0.0),
                  FusionRule("ok", "ok", 0.7, 0.3), FusionRule("ok", "good", 0.5, 0.5),
                  FusionRule("good", "bad", 1.0, 0.0), FusionRule("good", "ok", 0.9, 0.1),
                  FusionRule("good", "good", 0.8, 0.2))
USABILITY_CLASSES = {"binary": ("bad", "good"), "ternary": ("bad", "ok", "good")}


@dataclass(frozen=True)
class FusionConfig:
    enabled: bool = opt(True, "weight the modalities by scene analysis; off = fixed weights below")
    classes: str = opt("binary", "usability classes: binary (bad, good) or ternary (bad, ok, good)",
                       choices=("binary", "ternary"))
    speed_threshold: float = opt(0.025, "V_st: slower targets make flow unusable (m/s)", lo=0.0, hi=10.0)
    distance_threshold: float = opt(0.5, "d_min: closer targets are checked for similar heading (m)", lo=0.0,
                                    hi=10.0)
    heading_threshold_deg: float = opt(25.0, "theta_min: heading difference below which flow is unusable "
                                       "near another target (degrees)", lo=0.0, hi=180.0)
    fixed_w_colour: float = opt(1.0, "colour weight when fusion is off", lo=0.0, hi=1.0)
    fixed_w_flow: float = opt(0.0, "flow weight when fusion is off", lo=0.0, hi=1.0)
    rule: tuple[FusionRule, ...] = opt((), "rule table [[fusion.rule]] {colour, flow, w_colour, w_flow} "
                                       "for every pair of classes; empty = the thesis's table")

    @property
    def rules(self) -> tuple[FusionRule, ...]:
        """The rule table in force (the configured one, else the default for ``classes``)."""
        if self.rule:
            return self.rule
        return _BINARY_RULES if self.classes == "binary" else _TERNARY_RULES


@dataclass(frozen=True)
class LightingConfig:
    enabled: bool = opt(True, "classify each camera's lighting and react to light changes")
    bins: int = opt(32, "bins N of the V-channel histogram (the classifier's feature)", lo=4, hi=256)
    model: str = opt("", "lighting classifier file; empty = the model shipped with mhtrack")
    # a reading at least every 10 s at 25 fps, so that a light change is seen within stability_frames readings
    every_n_frames: int = opt(2, "classify every n-th frame", lo=1, hi=250)
    stability_frames: int = opt(6, "readings a new lighting class, or a brightness more than 22 % from "
                                "the settled one (a light change), must persist before they count "
                                "(with every_n_frames: how long a lamp may flicker or settle)", lo=1, hi=1000)


@dataclass(frozen=True)
class ZoneConfig:
    name: str = opt("", "zone name")
    polygon: tuple[float, ...] = opt((), "floor polygon x0, y0, x1, y1, ... (m), at least 3 points",
                                     lo=-FLOOR_M, hi=FLOOR_M)
    safety_distance: float = opt(0.0, "robot zone: a target this close (m) raises an intrusion event; "
                                 "0 = plain zone (enter / leave only)", lo=0.0, hi=100.0)


@dataclass(frozen=True)
class ServerConfig:
    host: str = opt("127.0.0.1", "address the TCP and HTTP servers bind to")
    port: int = opt(7700, "TCP port of the target server", lo=1, hi=65535)
    http_port: int = opt(7701, "HTTP port of the dashboard; 0 = no dashboard", lo=0, hi=65535)
    token: str = opt("", "token that control commands must carry; empty = a random one made at start, "
                     "which serve and replay print once and write to a file only the user can read; "
                     "the MHTRACK_TOKEN variable and serve's --token-file or --token override it; never "
                     "copied into RUN/config.toml")
    max_clients: int = opt(64, "simultaneous clients (one more place is kept for a client whose first "
                           "request carries the token)", lo=1, hi=10_000)
    max_clients_per_peer: int = opt(56, "simultaneous clients from one address; all local processes share "
                                    "127.0.0.1, so it must cover the local clients, and the rest of "
                                    "max_clients stays for other hosts", lo=1, hi=10_000)
    idle_timeout_s: float = opt(10.0, "a connection that sends no valid request within this many seconds "
                                "is closed (one that has sent one is a client, however quiet)", lo=0.1,
                                hi=3600.0)
    max_subscriptions: int = opt(16, "subscriptions per client; one more is refused with "
                                 "too_many_subscriptions", lo=1, hi=1024)
    queue_length: int = opt(256, "updates queued per subscriber before the oldest are dropped", lo=1,
                            hi=100_000)
    max_line_bytes: int = opt(65536, "longest accepted request line", lo=64, hi=16 * 1024 * 1024)
    lifespan_ms: float = opt(500.0, "how long positions may be used after their frame set's capture "
                             "(milliseconds): each snapshot's valid_until is capture_time plus this; a "
                             "client treats the workspace as occupied once it has passed", lo=1.0, hi=60_000.0)
    heartbeat_ms: float = opt(200.0, "period of the heartbeat every subscriber gets, frames or not, with "
                              "the health (milliseconds)", lo=10.0, hi=10_000.0)
    deadline_ms: float = opt(500.0, "a running tracker that processes no frame set for this long "
                             "(milliseconds) raises deadline_missed and is not ok until frames flow "
                             "again; also the processing lag (capture to publication) above which "
                             "positions count as unreliable. Must exceed the source's frame period",
                             lo=10.0, hi=60_000.0)
    allowed_hosts: tuple[str, ...] = opt((), "host names the dashboard also answers to in the Host and "
                                         "Origin headers (a DNS name of this machine, a reverse proxy); "
                                         "empty = only the address it was reached on (and localhost when "
                                         "that is a loopback address)")
    zone: tuple[ZoneConfig, ...] = opt((), "named floor zones [[server.zone]] {name, polygon, "
                                       "safety_distance} watched for enter / leave / intrusion events")


@dataclass(frozen=True)
class RecorderConfig:
    enabled: bool = opt(True, "write tracks.csv and events.jsonl to the run folder")
    video: bool = opt(False, "also write an annotated video of all views")
    top_view: bool = opt(True, "also write a top-view picture of the trajectories")
    fsync: bool = opt(False, "fsync tracks.csv and events.jsonl after every frame, so that a power cut loses "
                      "at most the frame in flight (the flush alone survives only a crash of mhtrack); "
                      "costs a disk write per frame")


@dataclass(frozen=True)
class Config:
    device: DeviceConfig = DeviceConfig()
    cameras: CamerasConfig = CamerasConfig()
    areas: AreasConfig = AreasConfig()
    background: BackgroundConfig = BackgroundConfig()
    flow: FlowConfig = FlowConfig()
    detector: DetectorConfig = DetectorConfig()
    tracker: TrackerConfig = TrackerConfig()
    occlusion: OcclusionConfig = OcclusionConfig()
    fusion: FusionConfig = FusionConfig()
    lighting: LightingConfig = LightingConfig()
    server: ServerConfig = ServerConfig()
    recorder: RecorderConfig = RecorderConfig()


SECTIONS = tuple(f.name for f in dataclasses.fields(Config))


# parsing and validation ---------------------------------------------------------------------

def _toml_key(f: dataclasses.Field) -> str:
    return f.metadata.get("toml_key") or f.name


def _type_name(tp) -> str:
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


_SHORT = reprlib.Repr()  # a file may hold a value of any size; a message shows its start and end
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxdict = 2, 6, 4
_SHORT.maxstring = _SHORT.maxlong = _SHORT.maxother = 40


def _shown(value) -> str:
    """``repr(value)``, cut to about 40 characters per item for a one-line message."""
    return _SHORT.repr(value)


def _check_range(value, meta) -> str | None:
    lo, hi, choices = meta.get("lo"), meta.get("hi"), meta.get("choices")
    if choices is not None and value not in choices:
        return f"must be one of {', '.join(repr(c) for c in choices)}"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            return "must be finite"
        below = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
        above = hi is not None and value > hi
        if below or above:
            left = "(" if meta.get("lo_open") else "["
            return f"must be in {left}{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
    return None


def _scalar(value, tp, where: str, meta, problems: list[str]):
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        try:
            value = float(value)
        except OverflowError:
            problems.append(f"{where}: must be finite, got an integer too large for a number")
            return None
    ok = isinstance(value, tp) and not (tp is int and isinstance(value, bool))
    if not ok:
        problems.append(f"{where}: expected {_type_name(tp)}, got {type(value).__name__} {_shown(value)}")
        return None
    if tp is str and not _utf8(value):
        problems.append(f"{where}: must be Unicode text (a lone surrogate has no TOML spelling), "
                        f"got {_shown(value)}")
        return None
    msg = _check_range(value, meta)
    if msg:
        problems.append(f"{where}: {msg}, got {_shown(value)}")
        return None
    return value


def _utf8(text: str) -> bool:
    """Whether ``text`` encodes as UTF-8 (a command-line argument of non-UTF-8 bytes holds surrogates)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _build(cls, table, where: str, problems: list[str]):
    if not isinstance(table, dict):
        problems.append(f"{where}: expected a table, got {type(table).__name__} {_shown(table)}")
        return cls()
    hints = typing.get_type_hints(cls)
    fields = {_toml_key(f): f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            problems.append(f"{where}.{key}: unknown key{hint}; allowed: {', '.join(fields)}")
    values = {}
    for key, f in fields.items():
        if key not in table:
            continue
        value, tp, here = table[key], hints[f.name], f"{where}.{key}"
        n_before = len(problems)
        if dataclasses.is_dataclass(tp):
            result = _build(tp, value, here, problems)
        elif typing.get_origin(tp) is tuple:
            result = _tuple(value, tp, here, f.metadata, problems)
        else:
            result = _scalar(value, tp, here, f.metadata, problems)
        if len(problems) == n_before:
            values[f.name] = result
    return cls(**values)


def _tuple(value, tp, where: str, meta, problems: list[str]):
    item_tp = typing.get_args(tp)[0]
    if not isinstance(value, list):
        problems.append(f"{where}: expected a list, got {type(value).__name__} {_shown(value)}")
        return None
    if meta.get("length") is not None and len(value) != meta["length"] and not (meta.get("empty_ok") and not value):
        problems.append(f"{where}: expected a list of {meta['length']} values, got {len(value)}")
        return None
    out = []
    for i, v in enumerate(value):
        if dataclasses.is_dataclass(item_tp):
            out.append(_build(item_tp, v, f"{where}[{i}]", problems))
        else:
            item_meta = {k: meta.get(k) for k in ("lo", "hi", "lo_open")}
            out.append(_scalar(v, item_tp, f"{where}[{i}]", item_meta, problems))
    return tuple(out)


def _cross_checks(cfg: Config, problems: list[str]) -> None:
    n_before = len(problems)
    for key in ("tracking_area", "detection_area"):
        if not getattr(cfg.areas, key):
            continue  # taken from the input (mhtrack.rig.resolve_areas)
        x0, y0, x1, y1 = getattr(cfg.areas, key)
        if not (x0 < x1 and y0 < y1):
            problems.append(f"areas.{key}: needs xmin < xmax and ymin < ymax, got {[x0, y0, x1, y1]}")
    t, d = cfg.areas.tracking_area, cfg.areas.detection_area
    if (len(problems) == n_before and t and d
            and not (t[0] <= d[0] and t[1] <= d[1] and d[2] <= t[2] and d[3] <= t[3])):
        problems.append(f"areas.detection_area: must lie inside areas.tracking_area {list(t)}, got {list(d)}")
    b = cfg.background
    if not b.var_min <= b.var_init <= b.var_max:
        problems.append(f"background.var_init: must lie in [var_min, var_max] = [{b.var_min}, {b.var_max}], "
                        f"got {b.var_init}")
    classes = USABILITY_CLASSES[cfg.fusion.classes]
    seen = set()
    for i, r in enumerate(cfg.fusion.rule):
        for attr in ("colour", "flow"):
            if getattr(r, attr) not in classes:
                problems.append(f"fusion.rule[{i}].{attr}: must be one of {', '.join(classes)} "
                                f"(fusion.classes = '{cfg.fusion.classes}'), got {_shown(getattr(r, attr))}")
        total = r.w_colour + r.w_flow
        if not (abs(total - 1.0) < 1e-6 or total == 0.0):
            problems.append(f"fusion.rule[{i}]: w_colour + w_flow must be 1 (or both 0: target lost), "
                            f"got {r.w_colour} + {r.w_flow}")
        seen.add((r.colour, r.flow))
    if cfg.fusion.rule:
        missing = [f"({c}, {f})" for c in classes for f in classes if (c, f) not in seen]
        if missing:
            problems.append(f"fusion.rule: no rule for {', '.join(missing)}")
    names = set()
    for i, z in enumerate(cfg.server.zone):
        if not z.name.strip():
            problems.append(f"server.zone[{i}].name: must be a non-empty string")
        elif z.name in names:
            problems.append(f"server.zone[{i}].name: zone {_shown(z.name)} is defined twice")
        names.add(z.name)
        if len(z.polygon) < 6 or len(z.polygon) % 2:
            problems.append(f"server.zone[{i}].polygon: needs x, y pairs of at least 3 points, "
                            f"got {len(z.polygon)} numbers")
    total = cfg.fusion.fixed_w_colour + cfg.fusion.fixed_w_flow
    if abs(total - 1.0) > 1e-6:
        problems.append(f"fusion.fixed_w_colour + fusion.fixed_w_flow: must be 1, got {total}")


def from_dict(data: dict, source: str = "config") -> Config:
    """Validate a parsed TOML document and build a :class:`Config` (missing keys take defaults)."""
    problems: list[str] = []
    cfg = _build(Config, data, "", problems)
    if not problems:
        _cross_checks(cfg, problems)
    if problems:
        raise ConfigError([p.lstrip(".") for p in problems], source)
    return cfg


def read_toml(path: str | Path, error=ConfigError, kind: str = "config") -> tuple[dict, str]:
    """(parsed data, text) of a TOML file; an unreadable or invalid file raises ``error`` (a
    :class:`ConfigError` class) naming the path."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error([f"cannot read the {kind} file ({exc.strerror})"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise error([f"not UTF-8 text (byte {exc.start}), as TOML must be"], str(path)) from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise error([f"not valid TOML: {exc}"], str(path)) from None
    except ValueError:  # an integer of more digits than Python converts
        raise error([f"not readable: an integer of more than {sys.get_int_max_str_digits()} digits"],
                    str(path)) from None
    except RecursionError:  # tomllib reads nested arrays and inline tables recursively
        raise error(["not readable: arrays or tables nested too deeply"], str(path)) from None


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate a TOML config file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    data, _ = read_toml(path)
    return from_dict(data, str(path))


def to_dict(cfg) -> dict:
    """The config as plain TOML-ready data (the inverse of :func:`from_dict`)."""
    out = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out[_toml_key(f)] = to_dict(value)
        elif isinstance(value, tuple):
            out[_toml_key(f)] = [to_dict(v) if dataclasses.is_dataclass(v) else v for v in value]
        else:
            out[_toml_key(f)] = value
    return out


def with_value(cfg: Config, dotted_key: str, value) -> Config:
    """A copy of ``cfg`` with one key (``section.key``) changed, validated like a file."""
    data = to_dict(cfg)
    section, _, key = dotted_key.partition(".")
    if section not in data or not key:
        raise ConfigError([f"{dotted_key}: unknown key; sections: {', '.join(SECTIONS)}"])
    data[section][key] = value
    return from_dict(data)


def without_token(cfg: Config) -> Config:
    """``cfg`` with ``[server] token`` blank, for the copies of a configuration that others may read
    (``RUN/config.toml``): the token is a secret."""
    return dataclasses.replace(cfg, server=dataclasses.replace(cfg.server, token=""))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        # a TOML basic string: backslash and quote escaped, control characters as \uXXXX
        return '"' + "".join(f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F
                             else "\\" + c if c in '\\"' else c for c in v) + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def dump_toml(cfg: Config) -> str:
    """TOML text that :func:`load_config` reads back into an equal :class:`Config`."""
    lines = []
    for section, table in to_dict(cfg).items():
        lines.append(f"[{section}]")
        arrays = []
        for key, value in table.items():
            if isinstance(value, list) and value and isinstance(value[0], dict):
                arrays.append((key, value))
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        for key, rows in arrays:
            for row in rows:
                lines.append(f"[[{section}.{key}]]")
                lines.extend(f"{k} = {_toml_value(v)}" for k, v in row.items())
        lines.append("")
    return "\n".join(lines)


def describe_keys(cls=Config, prefix: str = "") -> list[tuple[str, str, str, object, str]]:
    """(dotted key, type, allowed values, default, description) for every key."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        key = f"{prefix}{_toml_key(f)}"
        if dataclasses.is_dataclass(tp):
            rows.extend(describe_keys(tp, f"{key}."))
            continue
        m = f.metadata
        if m.get("choices"):
            allowed = " / ".join(str(c) for c in m["choices"])
        elif m.get("lo") is not None or m.get("hi") is not None:
            left = "(" if m.get("lo_open") else "["
            allowed = f"{left}{m.get('lo', '-inf') if m.get('lo') is not None else '-inf'}, " \
                      f"{m['hi'] if m.get('hi') is not None else 'inf'}]"
        else:
            allowed = ""
        rows.append((key, getattr(tp, "__name__", str(tp)), allowed, f.default, m.get("doc", "")))
    return rows


def documented_toml() -> str:
    """The default configuration as TOML with every key's description and allowed values as a
    comment (the text of ``configs/default.toml``; ``mhtrack config --defaults`` prints it)."""
    cfg = Config()
    lines = ["# mhtrack configuration: every key with its default. Any key may be left out.",
             "# Validate a file with: mhtrack config --check FILE", ""]
    rows = {key: (allowed, doc) for key, _, allowed, _, doc in describe_keys()}
    for section, table in to_dict(cfg).items():
        lines.append(f"[{section}]")
        for key, value in table.items():
            allowed, doc = rows[f"{section}.{key}"]
            note = f"  # {doc}" + (f"; allowed: {allowed}" if allowed else "")
            if section == "fusion" and key == "rule":
                lines.append(f"# {key}: {doc}. The default binary table, spelled out:")
                continue
            if section == "server" and key == "zone":
                lines.append(f"# {key}: {doc}; none by default. For example:")
                lines.append('# [[server.zone]]')
                lines.append('# name = "robot_cell"')
                lines.append('# polygon = [3.0, 3.0, 4.0, 3.0, 4.0, 4.0, 3.0, 4.0]')
                lines.append('# safety_distance = 0.5')
                continue
            lines.append(f"{key} = {_toml_value(value)}{note}")
        if section == "fusion":
            for r in cfg.fusion.rules:
                lines.append("[[fusion.rule]]")
                lines.append(f"colour = {_toml_value(r.colour)}")
                lines.append(f"flow = {_toml_value(r.flow)}")
                lines.append(f"w_colour = {r.w_colour!r}")
                lines.append(f"w_flow = {r.w_flow!r}")
        lines.append("")
    return "\n".join(lines)
