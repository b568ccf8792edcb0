"""The one typed configuration tree of the pipeline.

CLI flags, YAML files and ROS parameters all map onto the same dotted names (``frontend.ba_downsample``).
Defaults here equal ``config/params.yaml``; a test keeps the two in agreement.
"""
from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sginit_ros.modes import MODE_NAMES

NODE_NAME = "vo_node"


class ConfigError(ValueError):
    """A configuration value is unknown, ill-typed or out of range."""


@dataclass
class InputConfig:
    image_topic: str = "/camera/image_raw"
    camera_info_topic: str = "/camera/camera_info"
    compressed: bool = False  # subscribe to sensor_msgs/CompressedImage on image_topic
    queue_size: int = 4  # frames waiting for the worker; live mode drops the oldest
    warmup_queue_size: int = 30  # with frontend.max_mapping_lag >= 0: the bound until drained after a warm-up
    max_stamp_jump_s: float = 10.0  # a frame stamped more than this after the previous one is refused (a clock
    # glitch), unless the next frame continues from it (a real gap: the tracker resets); 0 = no limit


@dataclass
class FramesConfig:
    odom_frame: str = "odom"
    camera_frame: str = ""  # empty: the frame_id of the incoming images (camera_optical_frame where that is empty)
    base_frame: str = ""  # empty: publish the camera pose; else the base pose
    # T_base_cam as x y z qx qy qz qw, used only when base_frame is set.
    base_from_camera: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    publish_tf: bool = True


@dataclass
class FrontendConfig:
    """The engine's settings; docs/CONFIG.md gives each one's meaning and the evidence for its default."""
    image_height: int = 192  # working resolution; inputs are resized, K scaled with them
    image_width: int = 640
    crop_center_y: float = -1.0  # >= 0: inputs of another aspect ratio are first cropped to the working one, a
    # band of rows centred at this fraction of the height (the horizon's); -1: resized as they are (squashed)
    ba_downsample: int = 8  # BA grid = working resolution / ba_downsample
    motion_threshold: float = 2.4  # mean flow (BA-grid px) that makes a new keyframe
    mapped_motion_threshold: float = 0.0  # > 0: the same once the warm-up is mapped (wider baselines; 0: the above)
    max_keyframe_gap: int = 4  # frames after which a moving camera gets a keyframe anyway
    min_keyframe_gap: int = 1  # after the warm-up, at most one keyframe per this many frames (1 = no cap)
    warmup_keyframes: int = 8
    window_keyframes: int = 12  # keyframes optimised together; older ones are frozen
    edge_radius: int = 1  # new keyframes connect to this many previous ones, both ways (DIS reads long edges short)
    init_edge_radius: int = 3  # warm-up graph: all pairs |i - j| <= this
    init_iterations: int = 8  # update-operator rounds of the warm-up
    update_iterations: int = 2  # update-operator rounds per new keyframe (each re-runs DIS from the estimate)
    ba_iterations: int = 2  # Gauss-Newton iterations per round
    huber_px: float = 0.5  # flow residuals' Huber threshold (BA px; 0: least squares): DIS's confidence misses
    # consistent-but-wrong matches at large motion
    flow_preset: str = "medium"  # DIS preset of the update operator: ultrafast | fast | medium
    motion_filter_preset: str = "auto"  # DIS preset deciding keyframes, or auto (the init mode's, live too)
    flow_threads: int = 0  # edges (or an edge's two directions) measured at once, one DIS each, and the window BA
    # step's threads; 0 = auto (2 in batch runs, 1 in vo_node, whose tracking thread competes); the numbers do not change
    flow_prewarp: bool = True  # a recomputed edge's DIS measures the residual against the image warped by the
    # estimate's flow: DIS reads large flows short even from the true start
    flow_residual_preset: str = ""  # DIS preset of those residual looks; "" = flow_preset
    fb_sigma: float = 0.5  # forward-backward consistency scale, full-resolution pixels (outliers weighted hard)
    photo_sigma: float = 12.0  # photometric error scale, grey levels
    flow_recompute_px: float = 0.25  # an edge's flow is recomputed when its induced flow moved this much (BA px)
    flow_recompute_window: int = 2  # only edges touching the newest this many keyframes are recomputed (0 = all)
    final_global_ba: bool = False  # before the trajectory is written, a BA over a denser graph of the newest
    # global_ba_keyframes, flows measured afresh (retired keyframes keep their image for it)
    global_ba_keyframes: int = 200  # the dense pose system is 6 x this wide
    global_ba_edge_radius: int = 2  # denser than the window's graph: a step's length is tied to several neighbours
    global_ba_rounds: int = 3  # rounds of (update operator -> BA)
    global_ba_iterations: int = 4  # Gauss-Newton iterations per round
    global_ba_reuse_px: float = 0.0  # > 0: round 1 keeps the window's last flow of an edge whose induced flow has
    # moved less than this since (mean, BA px)
    keyframe_removal_px: float = 0.0  # > 0: DROID's drop of the third-newest keyframe within 2x this of both (BA px)
    mapping_schedule: str = "auto"  # pipelined: keyframe k's window optimisation runs on a second thread while
    # the tracker goes on and is written back when keyframe k+1 is made (a fixed schedule: the same poses at any
    # speed that drops no frame); inline: before the next frame (vo_node live: on a background thread); auto: inline
    defer_depth_prior: bool = True  # background mapping: a new keyframe's DepthNet runs on the mapper thread, not
    # in its frame's track() (lower latency at keyframes; the motion filter meanwhile starts from a placeholder
    # depth: as accurate over nine drives with the mapper one keyframe behind, docs/RESULTS.md)
    max_pending_keyframes: int = 1  # background mapping: up to this many keyframes waiting are optimised one per
    # window round, as in line; more, all in one round (the mapper catches up). 1: always all at once (docs/RESULTS.md)
    max_mapping_lag: int = 0  # background mapping: track() waits while more keyframes wait for the mapper; -1 never
    min_valid_fraction: float = 0.02  # below this share of confident pixels the tracker is lost
    keyframe_photo_error: float = 9.0  # median grey-level error of the motion-filter flow that forces a keyframe
    two_view_guess: bool = True  # new keyframes start from an essential-matrix pose (else the initializer's)
    two_view_rotation: bool = True  # with a PoseNet pose: its rotation from the essential matrix instead
    flow_guess_min_px: float = 0.0  # the motion filter starts from the priors' flow where that is this long (BA px)
    # The next five act only where DepthNet gave a keyframe its depth; off: they fail where DepthNet is wrong.
    map_depth_start: bool = False  # after the warm-up: the last keyframe's depth splatted in, DepthNet in the holes
    warmup_flow_guess: bool = False  # the motion filter starts from the priors' induced flow in the warm-up too
    warmup_depth_scale: bool = False  # the warm-up's steps searched to DepthNet's scale (photometric), held by the anchor
    depth_prior_weight: float = 0.0  # alpha of a DBA residual pulling inverse depth towards DepthNet's (0 = off)
    depth_scale_weight: float = 0.0  # beta of the DBA's depth-scale prior: each keyframe's scale held at the
    # warm-up's ratio to DepthNet, not its shape (0 = off)
    scale_anchor_gain: float = -1.0  # -1 = auto (the init mode's); 0-1: after each window BA, rescale the window by
    # this power of its scale drift against DepthNet (backend/scale.py)
    covariance_flow_sigma_px: float = 1.0  # the flow's noise per unit confidence (BA px) (frontend/covariance.py)
    covariance_scale_sigma: float = 0.002  # a keyframe step's relative scale change, kept by the map from then on
    covariance_scale_turn_sigma: float = 0.4  # and more of it per radian the step turns (views turn over)
    covariance_heading_sigma: float = 0.1  # a keyframe step's heading uncertainty per radian it turns


DIS_PRESETS = ("ultrafast", "fast", "medium")
MAPPING_SCHEDULES = ("auto", "pipelined", "inline")
PRIORS_PRECISIONS = ("auto", "fp32", "bf16", "int8")  # the priors networks' arithmetic (sginit_ros.priors.api)
PRIORS_RUNTIMES = ("auto", "torch", "onnxruntime", "openvino")  # where they run (sginit_ros.priors.runtime)

# `sginit run --global-ba PROFILE`: the frontend settings it stands for (none: the window's result; full: the
# configured rounds, every edge measured afresh; fast: one round that keeps the window's flow where the estimate
# barely moved, most of full's gain for a fraction of its time)
GLOBAL_BA_PROFILES = {
    "none": {"frontend.final_global_ba": False},
    "full": {"frontend.final_global_ba": True},
    "fast": {"frontend.final_global_ba": True, "frontend.global_ba_rounds": 1, "frontend.global_ba_reuse_px": 0.5},
}
DEFAULT_GLOBAL_BA = "fast"  # what `sginit run` and the demo finish with unless told otherwise


@dataclass
class InitConfig:
    mode: str = "default"  # one of sginit_ros.modes.MODE_NAMES
    priors_path: str = ""  # checkpoint file for the priors modes; empty: the shipped default (priors/shipped.py)
    priors_precision: str = "auto"  # the networks' arithmetic: fp32 | bf16 | int8 (ONNX Runtime) | auto = bf16 on a
    # CPU with native bf16 (AVX512-BF16 or AMX), else fp32 (emulated bf16 is slower)
    priors_runtime: str = "auto"  # torch | onnxruntime | openvino | auto = on a CPU onnxruntime for fp32 and int8,
    # openvino for bf16; torch on CUDA


@dataclass
class OutputConfig:
    path_max_length: int = 1024  # poses kept in the published nav_msgs/Path
    trajectory_dir: str = "trajectories"  # ~/save_trajectory and shutdown: a new TIMESTAMPED folder in it each time
    publish_depth: bool = True


@dataclass
class ScaleConfig:
    camera_height_m: float = 0.0  # > 0: the camera's height above the road (KITTI's 1.65 m) gives the map metric
    # scale: trajectories and depth in metres (frontend/metric_scale.py); 0 = map units (monocular, up to scale)


@dataclass
class FoxgloveConfig:
    enabled: bool = False  # vo_node serves a live view over the Foxglove WebSocket protocol (sginit_ros/viewer.py)
    host: str = "127.0.0.1"  # loopback only by default; 0.0.0.0 serves every interface
    port: int = 8765


@dataclass
class SginitConfig:
    device: str = "cpu"  # cpu | cuda | cuda:N
    engine_threads: int = 0  # torch CPU threads of the engine; 0 = auto: torch's default for batch runs, 1 in
    # vo_node, where the executor and DIS share the cores
    background_mapping: bool = True  # live vo_node with frontend.mapping_schedule inline: the window optimisation
    # runs on its own thread whenever it can and each frame's Odometry goes out before it (replay at rate 0
    # always optimises in line, for determinism)
    replay_bag: str = ""  # non-empty: the node replays this bag instead of subscribing
    replay_rate: float = 0.0  # 0 = as fast as possible, every frame; 1.0 = real time
    record_out: str = ""  # non-empty: write the outputs to this new MCAP bag
    input: InputConfig = field(default_factory=InputConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    init: InitConfig = field(default_factory=InitConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    foxglove: FoxgloveConfig = field(default_factory=FoxgloveConfig)

    def validate(self) -> "SginitConfig":
        """Range checks that types alone cannot express."""
        fe = self.frontend
        if fe.image_height % fe.ba_downsample or fe.image_width % fe.ba_downsample:
            raise ConfigError(
                f"frontend.image_height/image_width ({fe.image_height}x{fe.image_width}) must be "
                f"multiples of frontend.ba_downsample ({fe.ba_downsample})")
        for name in ("image_height", "image_width", "ba_downsample", "warmup_keyframes", "window_keyframes",
                     "edge_radius", "init_edge_radius", "min_keyframe_gap", "max_pending_keyframes"):
            if getattr(fe, name) <= 0:
                raise ConfigError(f"frontend.{name} must be positive, got {getattr(fe, name)}")
        if fe.max_mapping_lag < -1:
            raise ConfigError(f"frontend.max_mapping_lag must be -1 (no bound) or >= 0, got {fe.max_mapping_lag}")
        if fe.min_keyframe_gap > fe.max_keyframe_gap:
            raise ConfigError(f"frontend.min_keyframe_gap ({fe.min_keyframe_gap}) must not exceed "
                              f"frontend.max_keyframe_gap ({fe.max_keyframe_gap})")
        if fe.flow_preset not in DIS_PRESETS:
            raise ConfigError(f"frontend.flow_preset must be ultrafast, fast or medium, got {fe.flow_preset!r}")
        if fe.flow_residual_preset not in DIS_PRESETS + ("",):
            raise ConfigError("frontend.flow_residual_preset must be ultrafast, fast, medium or empty, "
                              f"got {fe.flow_residual_preset!r}")
        if fe.mapping_schedule not in MAPPING_SCHEDULES:
            raise ConfigError("frontend.mapping_schedule must be auto, pipelined or inline, "
                              f"got {fe.mapping_schedule!r}")
        if fe.motion_filter_preset not in DIS_PRESETS + ("auto",):
            raise ConfigError("frontend.motion_filter_preset must be ultrafast, fast, medium or auto, "
                              f"got {fe.motion_filter_preset!r}")
        if not (fe.crop_center_y == -1 or 0 <= fe.crop_center_y <= 1):  # also rejects NaN
            raise ConfigError(f"frontend.crop_center_y must be in [0, 1] or -1 (no crop), got {fe.crop_center_y}")
        for name in ("depth_prior_weight", "depth_scale_weight", "keyframe_removal_px", "global_ba_reuse_px",
                     "covariance_flow_sigma_px", "covariance_scale_sigma", "covariance_scale_turn_sigma",
                     "covariance_heading_sigma", "flow_guess_min_px", "mapped_motion_threshold"):
            if not getattr(fe, name) >= 0:  # also rejects NaN
                raise ConfigError(f"frontend.{name} must be >= 0, got {getattr(fe, name)}")
        if not (0 <= fe.scale_anchor_gain <= 1 or fe.scale_anchor_gain == -1):  # also rejects NaN
            raise ConfigError(f"frontend.scale_anchor_gain must be in [0, 1] or -1 (auto), got {fe.scale_anchor_gain}")
        for name in ("global_ba_keyframes", "global_ba_iterations"):
            if getattr(fe, name) < 2:
                raise ConfigError(f"frontend.{name} must be >= 2, got {getattr(fe, name)}")
        for name in ("global_ba_edge_radius", "global_ba_rounds"):
            if getattr(fe, name) < 1:
                raise ConfigError(f"frontend.{name} must be >= 1, got {getattr(fe, name)}")
        if fe.flow_threads < 0:
            raise ConfigError(f"frontend.flow_threads must be >= 0 (0 = auto), got {fe.flow_threads}")
        if fe.flow_recompute_window < 0:
            raise ConfigError(f"frontend.flow_recompute_window must be >= 0, got {fe.flow_recompute_window}")
        if fe.window_keyframes < fe.warmup_keyframes:
            raise ConfigError("frontend.window_keyframes must be >= frontend.warmup_keyframes")
        if self.init.priors_precision not in PRIORS_PRECISIONS:
            raise ConfigError(f"init.priors_precision must be one of {', '.join(PRIORS_PRECISIONS)}, "
                              f"got {self.init.priors_precision!r}")
        if self.init.priors_runtime not in PRIORS_RUNTIMES:
            raise ConfigError(f"init.priors_runtime must be one of {', '.join(PRIORS_RUNTIMES)}, "
                              f"got {self.init.priors_runtime!r}")
        if self.init.mode not in MODE_NAMES:
            raise ConfigError(f"init.mode must be one of {', '.join(MODE_NAMES)}, got {self.init.mode!r}")
        if self.replay_rate < 0:
            raise ConfigError(f"replay_rate must be >= 0, got {self.replay_rate}")
        if len(self.frames.base_from_camera) != 7:
            raise ConfigError("frames.base_from_camera needs 7 numbers: x y z qx qy qz qw")
        if self.engine_threads < 0:
            raise ConfigError(f"engine_threads must be >= 0 (0 = auto), got {self.engine_threads}")
        if not self.input.max_stamp_jump_s >= 0:
            raise ConfigError(f"input.max_stamp_jump_s must be >= 0, got {self.input.max_stamp_jump_s}")
        if not self.scale.camera_height_m >= 0:
            raise ConfigError(f"scale.camera_height_m must be >= 0 (0 = off), got {self.scale.camera_height_m}")
        if not 0 <= self.foxglove.port <= 65535:
            raise ConfigError(f"foxglove.port must be a TCP port (0-65535), got {self.foxglove.port}")
        for name in ("queue_size", "warmup_queue_size"):
            if getattr(self.input, name) < 1:
                raise ConfigError(f"input.{name} must be >= 1, got {getattr(self.input, name)}")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(f"device must be cpu, cuda or cuda:N, got {self.device!r}")
        return self


# --------------------------------------------------------------------------- flat view

def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted-name view of a config tree: {'frontend.ba_downsample': 8, ...}."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        name = prefix + f.name
        if dataclasses.is_dataclass(value):
            out.update(flatten(value, name + "."))
        else:
            out[name] = list(value) if isinstance(value, list) else value
    return out


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain-dict view (what YAML files hold)."""
    return dataclasses.asdict(cfg)


_EXPONENT_ONLY = re.compile(r"[-+]?\d+[eE][-+]?\d+")  # a float without a dot: 1e-4, 5E3


def _coerce(name: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name}: expected a list, got {value!r}")
        return [_coerce(f"{name}[{i}]", v, item) for i, v in enumerate(value)]
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{name}: expected true/false, got {value!r}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str) and _EXPONENT_ONLY.fullmatch(value.strip()):
            return float(value)  # YAML 1.1 (PyYAML) reads 1e-4 as a string; YAML 1.2 and ROS 2 as a number
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{name}: expected a string, got {value!r}")
    raise ConfigError(f"{name}: unsupported type {hint!r}")  # pragma: no cover


def with_global_ba(cfg: "SginitConfig", profile: str | None) -> "SginitConfig":
    """cfg finishing with a global-BA profile; None: DEFAULT_GLOBAL_BA, unless cfg asks for a final
    global BA of its own."""
    if profile is None:
        if cfg.frontend.final_global_ba:
            return cfg
        profile = DEFAULT_GLOBAL_BA
    if profile not in GLOBAL_BA_PROFILES:
        raise ConfigError(f"global BA profile must be one of {', '.join(GLOBAL_BA_PROFILES)}, got {profile!r}")
    return from_flat(GLOBAL_BA_PROFILES[profile], base=cfg)


def set_value(cfg: Any, dotted: str, value: Any) -> None:
    """Set one dotted name, type-checked; unknown names are rejected."""
    node = cfg
    parts = dotted.split(".")
    for part in parts[:-1]:
        child = getattr(node, part, None)
        if not dataclasses.is_dataclass(child):
            raise ConfigError(f"unknown configuration key {dotted!r}")
        node = child
    hints = _field_types(type(node))
    leaf = parts[-1]
    if leaf not in hints or dataclasses.is_dataclass(getattr(node, leaf)):
        raise ConfigError(f"unknown configuration key {dotted!r}")
    setattr(node, leaf, _coerce(dotted, value, hints[leaf]))


def _flatten_mapping(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten_mapping(value, name + "."))
        else:
            out[name] = value
    return out


def _unwrap_ros_params(data: dict[str, Any]) -> dict[str, Any]:
    """Accept the ROS params-file form `<node>: ros__parameters: {...}` or a bare tree."""
    if len(data) == 1:
        (key, inner), = data.items()
        if isinstance(inner, dict) and "ros__parameters" in inner:
            if key not in (NODE_NAME, f"/{NODE_NAME}", "/**"):
                raise ConfigError(f"params file is for node {key!r}, expected {NODE_NAME!r} or '/**'")
            return inner["ros__parameters"] or {}
    return data


def from_flat(values: dict[str, Any], base: SginitConfig | None = None) -> SginitConfig:
    cfg = from_dict(to_dict(base)) if base is not None else SginitConfig()  # a copy
    for name, value in values.items():
        set_value(cfg, name, value)
    return cfg.validate()


def from_dict(data: dict[str, Any]) -> SginitConfig:
    cfg = SginitConfig()
    for name, value in _flatten_mapping(_unwrap_ros_params(data)).items():
        set_value(cfg, name, value)
    return cfg.validate()


def load_yaml(path: str | Path) -> SginitConfig:
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping")
    try:
        return from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def dump_yaml(cfg: SginitConfig, ros_params: bool = True) -> str:
    """YAML text; with ros_params, in the form `--params-file` takes."""
    import yaml

    tree: dict[str, Any] = to_dict(cfg)
    if ros_params:
        tree = {NODE_NAME: {"ros__parameters": tree}}
    return yaml.safe_dump(tree, sort_keys=False)
