"""Configuration: one dataclass per concern, composed into `M2DAConfig`, with three presets.

Numpy-free and torch-free, so every part of the stack (simulator, service, tools) can read a
checkpoint's config. Units are SI (metres, seconds, radians) unless a field says otherwise.

    cfg = preset("lite")
    cfg = M2DAConfig.from_dict(json.loads(text))   # strict: unknown or mistyped fields raise
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field

PRESETS = ("paper", "lite", "tiny")
OBJECT_PROBABILITY_LOSSES = ("balanced_bce", "focal")
VIEWS = ("left", "front", "right", "front_da", "lidar")
CAMERA_BACKBONES = ("resnet18", "resnet34", "resnet50")


CONFIG_KEY = "m2da_config"  # the safetensors metadata entry that holds a checkpoint's config (`m2da.checkpoint`)


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the field and the value."""


def _check(ok: bool, name: str, value, want: str) -> None:
    if not ok:
        raise ConfigError(f"{name}={value!r}: expected {want}")


@dataclass(frozen=True)
class CameraConfig:
    """Camera crops fed to the model: resize the short side, then centre-crop a square (pixels).

    signal_region (top, bottom, left, right), fractions of the whole front image, and
    signal_size (rows, cols): the band above the road where traffic lights and stop signs
    stand, resized to signal_size for the traffic head's signal branch
    (`heads.traffic_signals`). The default is 120 x 320 pixels of a 400 x 300 image, where a
    light 30 m ahead is about 3 x 8 pixels; in the 160-pixel lite crop its lamp is one pixel.
    """

    front_resize: int = 256
    front_crop: int = 224
    side_resize: int = 160
    side_crop: int = 128
    signal_region: tuple[float, float, float, float] = (0.2, 0.6, 0.1, 0.9)
    signal_size: tuple[int, int] = (120, 320)
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)

    def __post_init__(self):
        for name in ("front", "side"):
            resize, crop = getattr(self, f"{name}_resize"), getattr(self, f"{name}_crop")
            _check(crop >= 32, f"camera.{name}_crop", crop, "an integer >= 32")
            _check(resize >= crop, f"camera.{name}_resize", resize, f">= {name}_crop ({crop})")
        _check(all(s > 0 for s in self.std), "camera.std", self.std, "three positive numbers")
        top, bottom, left, right = self.signal_region
        _check(0 <= top < bottom <= 1 and 0 <= left < right <= 1, "camera.signal_region", self.signal_region,
               "(top, bottom, left, right) fractions with top < bottom and left < right")
        _check(all(n >= 16 for n in self.signal_size), "camera.signal_size", self.signal_size, "(rows, cols) >= 16")


@dataclass(frozen=True)
class LidarConfig:
    """LiDAR bird's-eye-view histogram in the ego frame (x forward, y left; metres).

    Row 0 is the far edge (x = x_max), column 0 the left edge (y = y_max). Channel 0 counts
    points with z below `split_height`, channel 1 those from there up to `max_height`.
    Counts are clipped at `max_count` and divided by it, so cells lie in [0, 1].
    """

    x_min: float = -4.0
    x_max: float = 28.0
    y_min: float = -16.0
    y_max: float = 16.0
    resolution: float = 0.125
    split_height: float = 0.2
    min_height: float = -1.0
    max_height: float = 4.0
    max_count: float = 5.0

    @property
    def grid(self) -> tuple[int, int]:
        """(rows, cols) of the BEV image."""
        return (round((self.x_max - self.x_min) / self.resolution),
                round((self.y_max - self.y_min) / self.resolution))

    def __post_init__(self):
        _check(self.resolution > 0, "lidar.resolution", self.resolution, "> 0 metres")
        _check(self.x_max > self.x_min, "lidar.x_max", self.x_max, f"> x_min ({self.x_min})")
        _check(self.y_max > self.y_min, "lidar.y_max", self.y_max, f"> y_min ({self.y_min})")
        for span, name in ((self.x_max - self.x_min, "x"), (self.y_max - self.y_min, "y")):
            cells = span / self.resolution
            _check(abs(cells - round(cells)) < 1e-6 and round(cells) >= 32, f"lidar.{name} span", span,
                   f"a whole number (>= 32) of {self.resolution} m cells")
        _check(self.min_height < self.split_height < self.max_height, "lidar.split_height",
               self.split_height, f"between min_height ({self.min_height}) and max_height ({self.max_height})")
        _check(self.max_count > 0, "lidar.max_count", self.max_count, "> 0")


@dataclass(frozen=True)
class AttentionConfig:
    """Driver-attention (DA) predictor: MobileNetV2 encoder, priors, ConvGRU, decoder.

    The predictor sees the front crop resized to `input_size` (the crop itself in `paper`)
    and its map is resized back to the crop to weight it. `domains` name the datasets that
    get their own batch norm, priors and smoothing. `weight` is `a` in the front-image
    weighting img * (1 - a + a * S).
    """

    input_size: tuple[int, int] = (224, 224)
    width_mult: float = 1.0
    n_gaussians: int = 16
    bottleneck: int = 256
    gru_hidden: int = 128
    gru_kernel: int = 3
    decoder_channels: tuple[int, int, int] = (128, 64, 32)
    smoothing_kernel: int = 15
    domains: tuple[str, ...] = ("sim", "dreyeve", "bdda", "dada", "eyetrack")
    weight: float = 0.5

    def __post_init__(self):
        h, w = self.input_size
        _check(h % 32 == 0 and w % 32 == 0 and h >= 32 and w >= 32, "attention.input_size",
               self.input_size, "a (height, width) pair of multiples of 32")
        _check(self.width_mult > 0, "attention.width_mult", self.width_mult, "> 0")
        _check(self.gru_kernel % 2 == 1, "attention.gru_kernel", self.gru_kernel, "an odd integer")
        _check(self.smoothing_kernel % 2 == 1, "attention.smoothing_kernel", self.smoothing_kernel,
               "an odd integer")
        _check(len(self.domains) > 0 and len(set(self.domains)) == len(self.domains), "attention.domains",
               self.domains, "one or more distinct names")
        _check(0.0 <= self.weight <= 1.0, "attention.weight", self.weight, "a number in [0, 1]")


@dataclass(frozen=True)
class BackboneConfig:
    """Encoders: one ResNet shared by all camera views, one on the LiDAR BEV.

    `*_weights` are optional local state-dict files (torchvision layout, safetensors or
    a weights-only torch file); nothing is ever downloaded.
    """

    camera: str = "resnet50"
    lidar: str = "resnet18"
    camera_weights: str | None = None
    lidar_weights: str | None = None
    attention_weights: str | None = None

    def __post_init__(self):
        _check(self.camera in CAMERA_BACKBONES, "backbone.camera", self.camera, f"one of {CAMERA_BACKBONES}")
        _check(self.lidar in CAMERA_BACKBONES, "backbone.lidar", self.lidar, f"one of {CAMERA_BACKBONES}")


@dataclass(frozen=True)
class FusionConfig:
    """Which views feed the model and whether LVAFusion combines them.

    With `lvafusion=False` the tokens go straight into the encoder (InterFuser-style concat),
    the ablation of the paper's module study.
    """

    views: tuple[str, ...] = VIEWS
    lvafusion: bool = True

    def __post_init__(self):
        _check(len(self.views) > 0 and all(v in VIEWS for v in self.views)
               and len(set(self.views)) == len(self.views), "fusion.views", self.views,
               f"distinct names from {VIEWS}")
        if self.lvafusion:
            _check("lidar" in self.views and len(self.views) > 1, "fusion.views", self.views,
                   "'lidar' and at least one camera view when lvafusion is on")


@dataclass(frozen=True)
class TransformerConfig:
    """Width and depth of LVAFusion, the encoder and the decoder."""

    d_model: int = 256
    heads: int = 8
    ffn: int = 2048
    encoder_layers: int = 6
    decoder_layers: int = 6
    dropout: float = 0.1
    attention_dropout: float = 0.1  # on the attention weights; the Bernoulli masks over them cost a CPU step 20%
    token_mask_prob: float = 0.1
    # pre-norm layers (LayerNorm before each attention / FFN, and one after the stack). With the
    # paper's InterFuser-style post-norm, lite trained on a CPU's budget (1,100 steps) collapsed:
    # its decoder's output varied over an episode's frames by 0.04% of its scale (m2da.probe),
    # so the waypoints followed the target point alone and the heads saw nothing. Pre-norm (and
    # no attention dropout), 760 steps: 19%, and validation waypoint L1 1.23 m against 1.43 m.
    norm_first: bool = False

    def __post_init__(self):
        _check(self.d_model % self.heads == 0, "transformer.d_model", self.d_model,
               f"a multiple of heads ({self.heads})")
        _check(self.d_model % 4 == 0, "transformer.d_model", self.d_model, "a multiple of 4 (2D sine PE)")
        _check(self.encoder_layers >= 1 and self.decoder_layers >= 1, "transformer.layers",
               (self.encoder_layers, self.decoder_layers), "at least one encoder and one decoder layer")
        _check(0.0 <= self.dropout < 1.0, "transformer.dropout", self.dropout, "in [0, 1)")
        _check(0.0 <= self.attention_dropout < 1.0, "transformer.attention_dropout", self.attention_dropout,
               "in [0, 1)")
        _check(0.0 <= self.token_mask_prob < 1.0, "transformer.token_mask_prob", self.token_mask_prob,
               "in [0, 1)")


@dataclass(frozen=True)
class ObjectMapConfig:
    """The 20x20x7 object map in the ego frame.

    Cell (row, col) covers x in [x_max - (row+1)*cell, x_max - row*cell) and
    y in [y_max - (col+1)*cell, y_max - col*cell): row 0 is the far edge, column 0 the left.
    Channels: probability, dx, dy (box centre minus cell centre, m), yaw (rad, ego frame),
    length, width (m), speed (m/s).
    """

    grid: int = 20
    x_max: float = 20.0
    y_max: float = 10.0
    cell: float = 1.0
    threshold: float = 0.9

    channels = ("probability", "dx", "dy", "yaw", "length", "width", "speed")

    @property
    def x_min(self) -> float:
        return self.x_max - self.grid * self.cell

    @property
    def y_min(self) -> float:
        return self.y_max - self.grid * self.cell

    def __post_init__(self):
        _check(self.grid >= 2, "objects.grid", self.grid, "an integer >= 2")
        _check(self.cell > 0, "objects.cell", self.cell, "> 0 metres")
        _check(0.0 < self.threshold < 1.0, "objects.threshold", self.threshold, "in (0, 1)")


@dataclass(frozen=True)
class HeadsConfig:
    """Output heads: waypoint GRU, object-map MLP, traffic linear.

    object_bev: channels of the object map's LiDAR branch (`m2da.heads.BEVCells`), a small
    CNN on the BEV histogram pooled to the object grid whose features each cell's MLP reads
    beside its perception query; 0 (the paper) leaves it out.
    traffic_signals: channels of the traffic head's signal branch (`m2da.heads.SignalFeatures`),
    a small CNN on the front camera's signal band (`camera.signal_region`) whose pooled
    features the traffic head reads beside its query; 0 (the paper) leaves it out.
    waypoint_signals: the waypoint GRU reads the signal branch's features too (its starting
    state), so that the plan can tell a red light from a green one; False in the paper.
    signal_only: the traffic outputs read from the signal branch alone, not the decoder's
    traffic query, which knows where the car stands rather than what a light shows.
    traffic_own_signals: the traffic head reads a signal branch of its own (`M2DA.traffic_signals`,
    as wide), while the waypoint GRU keeps `M2DA.signals`; imported from a checkpoint without
    one, it starts as a copy of the shared branch. Fine-tuning what the traffic head reads then
    leaves the plan as it was. Needs waypoint_signals (else the one branch is the traffic head's).
    """

    waypoints: int = 10
    gru_hidden: int = 64
    object_hidden: int = 256
    object_bev: int = 0
    traffic_signals: int = 0
    waypoint_signals: bool = False
    signal_only: tuple[str, ...] = ()
    traffic_own_signals: bool = False
    traffic: tuple[str, str, str] = ("red_light", "stop_sign", "junction")

    def __post_init__(self):
        _check(self.waypoints >= 2, "heads.waypoints", self.waypoints, "an integer >= 2")
        _check(self.object_bev >= 0, "heads.object_bev", self.object_bev, "an integer >= 0 (0: no LiDAR branch)")
        _check(self.traffic_signals == 0 or self.traffic_signals >= 8, "heads.traffic_signals", self.traffic_signals,
               "0 (no signal branch) or an integer >= 8")
        _check(not self.waypoint_signals or self.traffic_signals > 0, "heads.waypoint_signals", self.waypoint_signals,
               "False without a signal branch (heads.traffic_signals=0)")
        _check(not self.signal_only or self.traffic_signals > 0, "heads.signal_only", self.signal_only,
               "() without a signal branch (heads.traffic_signals=0)")
        _check(set(self.signal_only) <= set(self.traffic), "heads.signal_only", self.signal_only,
               f"names among heads.traffic {self.traffic}")
        _check(not self.traffic_own_signals or self.waypoint_signals, "heads.traffic_own_signals",
               self.traffic_own_signals, "False unless the waypoint GRU reads signals (heads.waypoint_signals)")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper's appendix): total = sum of weight x term; `object_probability`
    names the occupancy term's form (`m2da.losses.object_map_loss`)."""

    waypoints: float = 0.8
    objects: float = 1.0
    traffic: float = 0.8
    red_light: float = 0.5
    stop_sign: float = 0.1
    junction: float = 0.1
    attention: float = 1.0
    kld: float = 0.9
    cc: float = 0.1
    sim: float = 0.1
    object_probability: str = "balanced_bce"

    def __post_init__(self):
        _check(self.object_probability in OBJECT_PROBABILITY_LOSSES, "loss.object_probability",
               self.object_probability, f"one of {OBJECT_PROBABILITY_LOSSES}")


TRACKER_DETECTIONS = ("object_map", "lidar")
# the tracker settings for the LiDAR's clusters (`TrackerConfig`), which `m2da-ship` stores in a
# checkpoint whose object map learnt nothing: `m2da-retune --set tracker.detections=lidar ...` the same.
# Clusters up to 6 m (cars) since session 39, when free-space evidence came to tell them from parked ones
LIDAR_TRACKING = {"detections": "lidar", "gate": 1.0, "max_age": 0.3, "min_hits": 5, "cluster_max_size": 6.0,
                  "evidence_hits": 3}


@dataclass(frozen=True)
class TrackerConfig:
    """Constant-velocity Kalman tracking of agents in a ground frame (`m2da.odometry`).

    `detections`: what the tracker tracks, 'object_map' (the model's decoded object map) or
    'lidar' (clusters of the LiDAR's obstacle cells, `m2da.lidar_objects`, for a checkpoint
    whose object map detects nothing). Cells within `cluster_gap` m join; clusters of fewer
    than `cluster_min_cells` cells or longer than `cluster_max_size` m are left out. Of
    LiDAR tracks, only those moving at `moving_speed` m/s or more, over the ground and
    against the ego (`AgentTracker._shown`), are output (a walker walks at 1.4), since what
    stands is the controller's static cells already. Clusters come every frame (20 Hz): a
    `gate` of 1 m and a `max_age` of 0.3 s keep a track from jumping to another cluster and
    coasting on at its speed. A new track starts at its detection's speed (a LiDAR cluster
    has none: at rest), within `velocity_noise` m/s (one standard deviation).
    With `car_length` m set (0: off), a moving LiDAR track that was once longer than a car is
    wide (`tracking.CAR_CLUSTER`) is a car: its clusters grow, along its velocity and across,
    to at least `car_length` x `car_width` m away from the sensor (`m2da.car_box`), since the
    LiDAR sees a far car's near faces only and its cluster's centre slides as more comes into view.
    A cluster's score is the fraction of its cells that the LiDAR saw free within
    `free_memory` s (`m2da.free_space`); a LiDAR track is output only once `evidence_hits`
    of its clusters within `free_memory` s scored `free_fraction` or more. What moves
    fills cells seen free; a parked car whose side comes into view does not, though its
    cluster's centre slides by at up to 2 m/s as the ego drives past (`long10` route 8).
    Without that evidence (0) clusters had to stay under 2 m, walkers and bicycles; with it
    (`LIDAR_TRACKING`) 6 m takes cars.
    """

    gate: float = 3.0
    max_age: float = 1.0
    min_hits: int = 2
    position_noise: float = 0.3
    acceleration_noise: float = 2.0
    velocity_noise: float = 2.0
    horizons: tuple[float, ...] = (0.5, 1.0)
    detections: str = "object_map"
    cluster_gap: float = 0.5
    cluster_min_cells: int = 2
    cluster_max_size: float = 2.0
    moving_speed: float = 0.8
    free_memory: float = 1.0
    free_fraction: float = 0.25
    evidence_hits: int = 0
    car_length: float = 0.0
    car_width: float = 1.9

    def __post_init__(self):
        _check(self.detections in TRACKER_DETECTIONS, "tracker.detections", self.detections,
               f"one of {TRACKER_DETECTIONS}")
        _check(self.cluster_gap >= 0, "tracker.cluster_gap", self.cluster_gap, ">= 0 metres")
        _check(self.cluster_min_cells >= 1, "tracker.cluster_min_cells", self.cluster_min_cells, ">= 1")
        _check(self.cluster_max_size > 0, "tracker.cluster_max_size", self.cluster_max_size, "> 0 metres")
        _check(self.free_memory > 0, "tracker.free_memory", self.free_memory, "> 0 seconds")
        _check(0 <= self.free_fraction <= 1, "tracker.free_fraction", self.free_fraction, "in [0, 1]")
        _check(self.evidence_hits >= 0, "tracker.evidence_hits", self.evidence_hits, ">= 0")
        _check(self.moving_speed >= 0, "tracker.moving_speed", self.moving_speed, ">= 0 m/s")
        _check(self.car_length >= 0, "tracker.car_length", self.car_length, ">= 0 metres")
        _check(self.car_width > 0, "tracker.car_width", self.car_width, "> 0 metres")
        _check(self.velocity_noise > 0, "tracker.velocity_noise", self.velocity_noise, "> 0 m/s")
        _check(self.gate > 0, "tracker.gate", self.gate, "> 0 metres")
        _check(self.max_age > 0, "tracker.max_age", self.max_age, "> 0 seconds")
        _check(self.min_hits >= 1, "tracker.min_hits", self.min_hits, ">= 1")


STEERING = ("pure_pursuit", "pid")


@dataclass(frozen=True)
class ControllerConfig:
    """PID controllers and the paper's safety heuristic (InterFuser's).

    Steer follows REP-103: +1 turns left (counter-clockwise), -1 right. It aims at the plan's
    point `aim_distance` m along it (continued straight past the last waypoint), or `aim_time` s
    of the current speed if that is further; pure pursuit takes the median curvature of its
    points from there to `aim_span` times as far (1: that point alone). `steering`
    'pure_pursuit' turns the front wheels to put the car on the circle through that point
    (`wheelbase` m, and steer 1 is `max_steer_angle` degrees of wheel: the simulator's car);
    'pid' is InterFuser's turn PID (`turn_pid`) on the angle to it divided by 90 degrees, always
    at `aim_distance`. A red light or stop sign caps the target speed at the speed that stops
    the car, at `stop_decel` m/s^2, past where the heads first said so by `stop_distance` m (a
    stop sign: 6 m stood the car 4.7 m back from a firing 10.7 m out, short of the stop
    zone, on `long10` route 0 in session 16; a red light: `light_stop_distance`, as its
    label starts at 10 m, 2 m before the line, where the expert stands; from 6 m the car
    stood 2.7 m back, where the output at green and at red were 0.21-0.26 and 0.33-0.39 in
    `make demo`; a firing as late as 4 m still stops it
    before the junction, 4 m past the line) or,
    if less and the car stood for a stop within the last `creep_window` s, or for any red light
    with `light_stop_expert`, by
    (v + `stop_margin`)^2 / (2 `stop_decel`) at the speed v the car had then (a red light's
    that fires again within `commit_after` m of its stop's end, the car not yet stood: what
    that stop had left if less, and no less than v^2 / (2 `stop_decel`)): the stop sign
    head learnt where the expert starts to stop (`sim_client.collect`), where its stop cap, at
    COMFORT_DECEL 2 m/s^2 to 1 m before the line, falls below its speed plus its STOPPING_MARGIN
    of 1.5 m/s: 8.6 m before the line at 4 m/s, 5.0 m at 2.5 m/s; the red light head, from 10 m
    before a light that says stop (LIGHT_LABEL_M), or that. A stop sign's stop counts only
    in the last 6 m before the line (the car's centre), so a stand with more than
    `stop_sign_slack` m of the stop's distance still to go does not count (the head fires
    7-9 m before the line whatever the speed): the car goes on when its plan does and stops
    again. A stop sign firing whose output falls under `stop_sign_threshold` before it has
    once read `stop_sign_confirm` is a glimpse, and its stop is dropped once the output has
    been under the threshold for `stop_sign_glimpse` s (confirm 0: none is; `m2da.ship`
    chooses confirm from validation frames, as it does the thresholds). Those outputs count
    as on until they have been below their thresholds for `signal_hold` s; the red light's also once it
    falls under `signal_drop` times
    (after the car has stood for it `red_light_patience` s, longer than a light's 18 s from
    yellow to green, `patience_drop` times, unless it is more than `patience_margin` over the
    lowest it read in the last `patience_window` s, longer than a yellow phase; and any fall
    while the learnt plan, not rising so, ends `patience_plan` m ahead or more (0: off))
    the highest it read since it fired (`controller.Held`); once on, the red light's stays on while it is at least
    `signal_release` times its threshold. After the car moved off from a stand for a red
    light, a firing within `commit_after` m stands it again at once, at stop_decel, and that
    stand's patience counts from the stand before it, but once its plan, with the output no
    more than `creep_margin` over the lowest it read in the last `patience_window` s, has ended
    `creep_plan` m ahead or more for `signal_hold` s, the car goes on (0, the default: off;
    10.5 in sessions 46-48, when it sent the car across two red lights: a creep's firing that
    is itself the light turning has no rise to see, `docs/eval/long10.md`), unless the
    output has been over the stand's lowest by that much for `signal_hold` s; from there
    until it has driven `commit_span` m (0: off) with the output off, it has gone on past the
    line and does not stop for that output (`Controller._after_stand`), nor drives slower than
    `commit_speed` m/s where its plan would (0: off; the safety program still brakes). A
    LiDAR BEV cell with at least `lidar_obstacle_points` points above the ground is an obstacle
    for the safety program (0: the tracks alone); the car
    stops `static_gap` m before such obstacles, and after standing blocked by them for
    `nudge_after` s (longer than a light's 18 s from yellow to green, so that a car queued at
    a red light is waited for; the count stops while the red light output holds the car),
    it steers around them, at most at `nudge_speed` m/s, by the least sideways
    shift (at most `nudge_max` m; 0: never) that frees `nudge_clear` m, as the car would drive
    it (`controller.Nudge`).
    With a plan that goes on straight (its end within `nudge_heading` degrees) it drives straight
    on, keeping to the heading it began with by the compass, and tries the overtaking side
    `pass_side` first; with a turning plan it drives that
    plan, shifted, or with `nudge_turns` false it waits. After `pass_after` s the shift may
    reach `pass_max` m. Before that, after `late_turn_after` s stood blocked, a turn whose
    plan going straight on first by at most `late_turn_max` m (0: never) would free is put off:
    the car goes straight on until the plan learnt there is free. A standing car moves off
    only once its free distance is at least `start_gap` m. Static points beside the body, from
    its centre to its front and at most `side_band` m off its sides (0: off), limit the steer
    toward them, so that the body's inner side keeps `side_margin` m from them in the turn;
    they are remembered there, moved with the car's own motion, where the LiDAR cannot see
    them (`side_memory`).
    The safety program sweeps a `collision_buffer` (length, width) box along the plan; it was
    3.7 m long, shorter than the car, which let its bumper reach what it stopped for. Static
    points already inside that box where the car stands are swept with its body alone
    (`ego_size`): with the margin nothing would be free, not even straight on.
    """

    steering: str = "pure_pursuit"
    wheelbase: float = 2.8
    max_steer_angle: float = 35.0
    aim_time: float = 1.2
    aim_span: float = 1.0
    turn_pid: tuple[float, float, float] = (1.25, 0.75, 0.3)
    speed_pid: tuple[float, float, float] = (5.0, 0.5, 1.0)
    pid_window: int = 40
    max_throttle: float = 0.75
    brake_ratio: float = 1.1
    brake_speed: float = 0.4
    max_speed_delta: float = 0.25
    aim_distance: float = 4.0
    waypoint_dt: float = 0.5
    safety_dt: float = 0.5
    max_accel: float = 1.0
    max_speed: float = 5.0
    collision_buffer: tuple[float, float] = (5.0, 2.3)  # m: the ego's 4.6 x 1.9 and 0.2 m all round
    ego_size: tuple[float, float] = (4.6, 1.9)  # m: the ego's body, for obstacle points already in the buffer
    sweep_step: float = 0.25
    sweep_distance: float = 25.0
    red_light_threshold: float = 0.5
    stop_sign_threshold: float = 0.5
    stop_sign_hold: float = 1.0
    stop_sign_slack: float = 2.0
    stop_sign_confirm: float = 0.75
    stop_sign_glimpse: float = 0.25
    stop_decel: float = 2.0
    stop_distance: float = 8.0
    light_stop_distance: float = 8.0
    light_stop_expert: bool = True
    stop_margin: float = 1.5
    creep_window: float = 10.0
    commit_after: float = 1.0
    creep_plan: float = 0.0
    creep_margin: float = 0.15
    commit_span: float = 20.0
    commit_speed: float = 2.5
    signal_hold: float = 2.0
    signal_release: float = 0.75
    signal_drop: float = 0.75
    red_light_patience: float = 20.0
    patience_drop: float = 0.95
    patience_margin: float = 0.05
    patience_window: float = 5.0
    patience_plan: float = 9.0
    lidar_obstacle_points: int = 2
    static_gap: float = 2.5
    nudge_after: float = 22.0
    nudge_max: float = 1.5
    nudge_clear: float = 10.0
    nudge_speed: float = 1.5
    nudge_heading: float = 10.0
    nudge_turns: bool = True
    pass_after: float = 30.0
    pass_max: float = 3.5
    pass_side: float = 1.0  # the side a straight nudge tries first: +1 left (right-hand traffic), -1 right
    start_gap: float = 1.0
    late_turn_after: float = 2.0
    late_turn_max: float = 5.0
    side_band: float = 1.0
    side_margin: float = 0.15

    def __post_init__(self):
        _check(self.pid_window >= 2, "controller.pid_window", self.pid_window, ">= 2")
        _check(self.aim_distance > 0, "controller.aim_distance", self.aim_distance, "> 0 metres")
        _check(self.aim_time >= 0, "controller.aim_time", self.aim_time, ">= 0 s")
        _check(self.aim_span >= 1, "controller.aim_span", self.aim_span, ">= 1 (1: the look-ahead point alone)")
        _check(self.steering in STEERING, "controller.steering", self.steering, f"one of {STEERING}")
        _check(self.wheelbase > 0, "controller.wheelbase", self.wheelbase, "> 0 m")
        _check(0 < self.max_steer_angle < 90, "controller.max_steer_angle", self.max_steer_angle, "in (0, 90) degrees")
        _check(0 < self.max_throttle <= 1, "controller.max_throttle", self.max_throttle, "in (0, 1]")
        _check(self.safety_dt > 0 and self.max_accel > 0 and self.max_speed > 0, "controller.safety",
               (self.safety_dt, self.max_accel, self.max_speed), "positive t, a_max and v_max")
        _check(self.stop_sign_slack >= 0, "controller.stop_sign_slack", self.stop_sign_slack, ">= 0 m")
        _check(0 <= self.stop_sign_confirm <= 1, "controller.stop_sign_confirm", self.stop_sign_confirm,
               "in [0, 1] (0: every firing stops the car)")
        _check(self.stop_sign_glimpse >= 0, "controller.stop_sign_glimpse", self.stop_sign_glimpse, ">= 0 s")
        _check(self.stop_decel > 0, "controller.stop_decel", self.stop_decel, "> 0 m/s^2")
        _check(self.stop_distance >= 0, "controller.stop_distance", self.stop_distance, ">= 0 m")
        _check(self.light_stop_distance >= 0, "controller.light_stop_distance", self.light_stop_distance, ">= 0 m")
        _check(self.stop_margin >= 0, "controller.stop_margin", self.stop_margin, ">= 0 m/s")
        _check(self.creep_window >= 0, "controller.creep_window", self.creep_window, ">= 0 s")
        _check(self.commit_after >= 0 and (self.commit_span == 0 or self.commit_after <= self.commit_span),
               "controller.commit_after, commit_span", (self.commit_after, self.commit_span),
               "0 <= commit_after <= commit_span m (commit_span 0: off)")
        _check(0 <= self.commit_speed <= self.max_speed, "controller.commit_speed", self.commit_speed,
               f"in [0, max_speed={self.max_speed}] m/s (0: off)")
        _check(self.signal_hold >= 0, "controller.signal_hold", self.signal_hold, ">= 0 s")
        _check(0 <= self.signal_drop < 1, "controller.signal_drop", self.signal_drop, "in [0, 1) (0: off)")
        _check(0 <= self.patience_margin < 1, "controller.patience_margin", self.patience_margin, "in [0, 1)")
        _check(self.patience_window > 0, "controller.patience_window", self.patience_window, "> 0 s")
        _check(self.patience_plan >= 0, "controller.patience_plan", self.patience_plan, ">= 0 m (0: off)")
        _check(self.creep_plan >= 0, "controller.creep_plan", self.creep_plan, ">= 0 m (0: off)")
        _check(0 <= self.creep_margin < 1, "controller.creep_margin", self.creep_margin, "in [0, 1)")
        _check(self.red_light_patience >= 0 and self.signal_drop <= self.patience_drop < 1,
               "controller.red_light_patience, patience_drop", (self.red_light_patience, self.patience_drop),
               f">= 0 s, and in [signal_drop, 1) = [{self.signal_drop}, 1)")
        _check(0 < self.signal_release <= 1, "controller.signal_release", self.signal_release,
               "in (0, 1]: a fraction of red_light_threshold")
        nudge = (self.static_gap, self.nudge_after, self.nudge_max, self.nudge_clear, self.nudge_speed)
        _check(min(nudge[:3]) >= 0 and min(nudge[3:]) > 0, "controller.nudge", nudge,
               "static_gap, nudge_after, nudge_max >= 0, nudge_clear and nudge_speed > 0")
        _check(0 <= self.nudge_heading < 90, "controller.nudge_heading", self.nudge_heading, "in [0, 90) degrees")
        _check(self.pass_after >= self.nudge_after and self.pass_max >= self.nudge_max, "controller.pass",
               (self.pass_after, self.pass_max),
               f">= (nudge_after, nudge_max) = ({self.nudge_after}, {self.nudge_max})")
        _check(self.pass_side in (1.0, -1.0), "controller.pass_side", self.pass_side,
               "1 (overtake on the left, right-hand traffic) or -1 (on the right)")
        _check(0 < min(self.ego_size) and all(e <= b for e, b in zip(self.ego_size, self.collision_buffer)),
               "controller.ego_size", self.ego_size, f"positive and within collision_buffer = {self.collision_buffer}")
        _check(self.start_gap >= 0, "controller.start_gap", self.start_gap, ">= 0 m")
        _check(0 <= self.late_turn_after <= self.nudge_after and self.late_turn_max >= 0, "controller.late_turn",
               (self.late_turn_after, self.late_turn_max), f"after in [0, nudge_after = {self.nudge_after}] s, "
               "max >= 0 m (0: never)")
        _check(self.side_band >= 0 and self.side_margin >= 0, "controller.side_band, side_margin",
               (self.side_band, self.side_margin), ">= 0 m (side_band 0: off)")
        _check(self.lidar_obstacle_points >= 0, "controller.lidar_obstacle_points", self.lidar_obstacle_points,
               ">= 0 points (0: no LiDAR obstacles)")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with a cosine schedule: one rate for the transformer and heads, one for backbones."""

    lr: float = 5e-4
    backbone_lr: float = 2e-4
    weight_decay: float = 0.05
    epochs: int = 25
    warmup_epochs: int = 1
    grad_clip: float = 10.0


@dataclass(frozen=True)
class M2DAConfig:
    """Everything a checkpoint needs to rebuild its model and run it."""

    name: str = "paper"
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    attention: AttentionConfig = field(default_factory=AttentionConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    objects: ObjectMapConfig = field(default_factory=ObjectMapConfig)
    heads: HeadsConfig = field(default_factory=HeadsConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> M2DAConfig:
        """Strict inverse of `to_dict`: unknown fields and wrong types raise ConfigError."""
        return _from_dict(cls, data, "config")

    def replace(self, **sections) -> M2DAConfig:
        """A copy with whole sections or section fields replaced: replace(transformer={'heads': 4})."""
        changes = {}
        for key, value in sections.items():
            current = getattr(self, key)
            if dataclasses.is_dataclass(current) and isinstance(value, dict):
                value = dataclasses.replace(current, **value)
            changes[key] = value
        return dataclasses.replace(self, **changes)


def override(cfg: M2DAConfig, *settings: str) -> M2DAConfig:
    """A copy with fields set from text: 'heads.object_bev=0', 'camera.signal_size=[96, 256]'.
    Each value is read as JSON (a bare word as a string); the result is checked like a stored
    config once all are set, so settings that only agree together may be given together."""
    return M2DAConfig.from_dict(apply_settings(cfg.to_dict(), settings, cfg.to_dict()))


def apply_settings(data: dict, settings, known: dict) -> dict:
    """`data`, a config dict whose sections may lack fields (a stored config older than
    today's), with `settings` ('SECTION.FIELD=VALUE', see `override`) set in place; each
    must name a field of `known`, a whole config dict."""
    for setting in settings:
        path, sep, text = setting.partition("=")
        section, dot, name = path.strip().partition(".")
        if not sep or not dot or not isinstance(known.get(section), dict) or name not in known[section]:
            raise ConfigError(f"setting {setting!r}: expected SECTION.FIELD=VALUE with a field of "
                              f"{sorted(k for k, v in known.items() if isinstance(v, dict))}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text.strip()
        data.setdefault(section, {})[name] = value
    return data


def config_differences(a: dict, b: dict, names: tuple[str, str], prefix: str = "") -> list[str]:
    """'section.field: A != B' for each field in which config dicts a and b differ, with
    `names` for a and b."""
    diffs = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            diffs += config_differences(va, vb, names, f"{prefix}{key}.")
        elif va != vb:
            diffs.append(f"{prefix}{key}: {names[0]} {va!r} != {names[1]} {vb!r}")
    return diffs


def _from_dict(cls, data, path: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{path}={data!r}: expected a mapping of fields")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{path}: unknown field(s) {unknown}; known: {sorted(names)}")
    kwargs = {key: _coerce(hints[key], value, f"{path}.{key}") for key, value in data.items()}
    return cls(**kwargs)


def _coerce(hint, value, path: str):
    """Convert a JSON value to the declared field type, or raise ConfigError naming it."""
    if dataclasses.is_dataclass(hint):
        return _from_dict(hint, value, path)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, path)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}={value!r}: expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}={value!r}: expected {len(args)} items")
        return tuple(_coerce(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}={value!r}: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}={value!r}: expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{path}={value!r}: expected a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}={value!r}: expected a string")
        return value
    raise ConfigError(f"{path}: unsupported field type {hint}")


def preset(name: str) -> M2DAConfig:
    """`paper` (the paper exactly), `lite` (CPU default) or `tiny` (tests)."""
    if name == "paper":
        return M2DAConfig(name="paper")
    if name == "lite":
        return M2DAConfig(
            name="lite",
            camera=CameraConfig(front_resize=192, front_crop=160, side_resize=112, side_crop=96),
            lidar=LidarConfig(resolution=0.25),
            attention=AttentionConfig(input_size=(96, 96), width_mult=0.35, n_gaussians=8, bottleneck=96,
                                      gru_hidden=64, decoder_channels=(48, 32, 16), smoothing_kernel=7),
            backbone=BackboneConfig(camera="resnet18", lidar="resnet18"),
            transformer=TransformerConfig(d_model=256, heads=8, ffn=512, encoder_layers=3, decoder_layers=2,
                                          attention_dropout=0.0, norm_first=True),
            heads=HeadsConfig(object_bev=32, traffic_signals=64, waypoint_signals=True,
                              signal_only=("red_light",)),
            loss=LossConfig(object_probability="focal"),
        )
    if name == "tiny":
        return M2DAConfig(
            name="tiny",
            camera=CameraConfig(front_resize=72, front_crop=64, side_resize=40, side_crop=32, signal_size=(32, 96)),
            lidar=LidarConfig(resolution=0.5),
            attention=AttentionConfig(input_size=(64, 64), width_mult=0.25, n_gaussians=4, bottleneck=32,
                                      gru_hidden=16, decoder_channels=(16, 16, 8), smoothing_kernel=5),
            backbone=BackboneConfig(camera="resnet18", lidar="resnet18"),
            transformer=TransformerConfig(d_model=32, heads=2, ffn=64, encoder_layers=1, decoder_layers=1),
            heads=HeadsConfig(object_hidden=32, object_bev=8, traffic_signals=8, waypoint_signals=True,
                              signal_only=("red_light",)),
            loss=LossConfig(object_probability="focal"),
        )
    raise ConfigError(f"preset={name!r}: expected one of {PRESETS}")
