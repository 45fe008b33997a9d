"""Configuration of the ROS 2 node (ROS-free, so it is tested without rclpy).

The node declares one ROS parameter per field below, reads
``config/panoimager.yaml`` (``/**: ros__parameters:``, so it applies under any node name and
namespace), accepts ``-p`` overrides, and logs every resolved value at start. Topic names are
relative (they resolve in the node's namespace, ``-r __ns:=/robot1``); ``output_dir`` expands
``$ROS_HOME`` (``~/.ros`` when unset) and ``~``. Pipeline settings beyond
these go through ``pipeline_overrides`` as ``key=value`` strings, exactly like
the CLI's ``--set``.
"""

from __future__ import annotations

import enum
import math
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from msg_adapters.slam_status import SlamStatusType
from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.core.presets import Preset
from panoimager_ros.prior.kinds import PriorKind


class TriggerPolicy(enum.Enum):
    """When the node runs a refinement job."""

    ON_FAILURE = "on_failure"  # run a job when SLAM reports failure / stays silent
    MANUAL = "manual"  # run only when ~/reconstruct is called


class ImageQos(enum.Enum):
    """QoS of the image subscriptions; the integers 0/1/2 of earlier versions are still accepted."""

    AUTO = "auto"  # match the publishers' reliability and durability (re-evaluated as they change)
    SENSOR_DATA = "sensor_data"  # rclpy's sensor-data profile (best effort, depth 5); was 0
    RELIABLE = "reliable"  # reliable, volatile; was 1
    BEST_EFFORT = "best_effort"  # best effort, volatile; was 2

    @classmethod
    def parse(cls, value: object, key: str = "qos_image") -> ImageQos:
        """An ImageQos from its name (or a legacy number); ConfigError names the parameter ``key`` otherwise."""
        if isinstance(value, cls):
            return value
        legacy = {"0": cls.SENSOR_DATA, "system_default": cls.SENSOR_DATA, "1": cls.RELIABLE, "2": cls.BEST_EFFORT}
        text = str(value).strip().lower()
        if text in legacy:
            return legacy[text]
        for member in cls:
            if text == member.value:
                return member
        raise ConfigError(key, f"expected one of {QOS_CHOICES}, got {value!r}")


QOS_CHOICES = "auto | reliable | best_effort | sensor_data (or 0 sensor_data, 1 reliable, 2 best_effort)"


class CompressedMode(enum.Enum):
    """Message type of the image topics; ROS booleans true/false are accepted."""

    AUTO = "auto"  # by the type the topic's publishers use (subscribing at once with a guess)
    TRUE = "true"  # sensor_msgs/CompressedImage
    FALSE = "false"  # sensor_msgs/Image

    @classmethod
    def parse(cls, value: object, key: str = "compressed") -> CompressedMode:
        """A CompressedMode from auto / true / false; ConfigError names the parameter otherwise."""
        if isinstance(value, cls):
            return value
        text = str(value).strip().lower()
        for member in cls:
            if text == member.value:
                return member
        raise ConfigError(key, f"expected auto, true or false, got {value!r}")


@dataclass
class NodeConfig:
    """The node's settings; the ROS parameters and config/panoimager.yaml use the same names."""

    image_topics: list[str] = field(default_factory=lambda: ["camera/pano/image_raw"])  # ERP panorama topics (relative: in the node's namespace)
    compressed: CompressedMode = CompressedMode.AUTO  # auto (by the topic's type), true (CompressedImage), false (Image)
    slam_status_topic: str = "slam/status"  # SLAM health topic (relative: in the node's namespace)
    slam_status_type: SlamStatusType = SlamStatusType.STRING  # string | bool | odometry | diagnostics
    slam_failure_states: list[str] = field(default_factory=lambda: ["NOT_INITIALIZED", "INITIALIZING", "LOST"])  # states that count as failure (string)
    slam_diagnostic_name: str = ""  # status name to watch for "diagnostics" ("" = any)
    slam_init_timeout: float = 10.0  # s without an OK status while panoramas arrive counts as failure (0 = off)
    num_panoramas: int = 4  # keyframes buffered and used per job (3-6)
    min_rotation_deg: float = 20.0  # minimum yaw between kept frames (unless parallax shows a new viewpoint)
    trigger_policy: TriggerPolicy = TriggerPolicy.ON_FAILURE  # on_failure | manual
    cooldown_s: float = 30.0  # minimum time between automatic jobs
    output_dir: str = "$ROS_HOME/panoimager"  # jobs go to output_dir/job_N/ ($ROS_HOME: ~/.ros when unset)
    world_frame_id: str = "panoimager_map"  # frame of the published map (z up, REP-103)
    camera_frame_id: str = "panoimager_camera"  # frame of the rendered image: the camera's body frame, on TF
    odom_topic: str = ""  # nav_msgs/Odometry of the robot: metric scale, gravity, TF map -> odom ("" = none)
    base_from_camera: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # camera body frame in the odometry's child frame: tx ty tz qx qy qz qw
    camera_height: float = 0.0  # metres of the camera above the floor: the scale without odometry (0 = unknown)
    publish_tf: bool = True  # broadcast world_frame_id -> odom and -> camera_frame_id on /tf after a job
    preset: Preset = Preset.FAST  # fast | default | quality (the pipeline preset of the jobs)
    prior: PriorKind = PriorKind.CLASSICAL  # classical | da3 | vggt | oracle
    completion: CompletionKind = CompletionKind.WARP_INPAINT  # warp_inpaint | diffusion | none
    qos_image: ImageQos = ImageQos.AUTO  # auto (match the publishers) | reliable | best_effort | sensor_data
    qos_depth: int = 10  # history depth of the image subscriptions (1-100)
    qos_status: ImageQos = ImageQos.AUTO  # QoS of the SLAM status subscription, as qos_image
    pipeline_overrides: list[str] = field(default_factory=list)  # extra "key=value" pipeline settings
    render_height: int = 256  # height of the ERP render published on ~/rendered/image
    arrival_height: int = 0  # frames are downscaled to this many rows on arrival (0 = the pipeline's max_pano_height)
    max_decoded_pixels: int = 8192 * 4096  # larger images (or compressed images decoding larger) are refused
    decode_queue: int = 4  # frames waiting for decoding; when full the oldest is dropped (1-64)
    decode_threads: int = 2  # threads decoding frames off the executor (1-8)
    max_frame_rate: float = 10.0  # frames/s per topic decoded for keyframe selection; faster streams are thinned (0 = all)

    def __post_init__(self) -> None:
        self.slam_status_type = parse_enum("slam_status_type", self.slam_status_type, SlamStatusType)
        self.preset = parse_enum("preset", self.preset, Preset)
        self.prior = parse_enum("prior", self.prior, PriorKind)
        self.completion = parse_enum("completion", self.completion, CompletionKind)
        self.trigger_policy = parse_enum("trigger_policy", self.trigger_policy, TriggerPolicy)
        self.compressed = CompressedMode.parse(self.compressed)
        self.qos_image = ImageQos.parse(self.qos_image)
        self.qos_status = ImageQos.parse(self.qos_status, "qos_status")
        for key, (low, high) in INT_RANGES.items():
            value = getattr(self, key)
            if not low <= value <= high:
                raise ConfigError(key, f"must be {low}-{high}, got {value}")
        for key in ("slam_init_timeout", "cooldown_s", "min_rotation_deg", "max_frame_rate", "camera_height"):
            value = getattr(self, key)
            if not (value >= 0 and math.isfinite(value)):
                raise ConfigError(key, f"must be a finite number >= 0, got {value}")
        if not self.image_topics:
            raise ConfigError("image_topics", "needs at least one topic")
        if any(not t.strip() for t in self.image_topics):
            raise ConfigError("image_topics", f"expected topic names, got {self.image_topics}")


E = typing.TypeVar("E", bound=enum.Enum)


def parse_enum(key: str, value: object, kind: type[E]) -> E:
    """``value`` (a member, or its value as text) as a member of ``kind``; a ConfigError lists the values."""
    if isinstance(value, kind):
        return value
    text = str(value).strip()
    for member in kind:
        if text == member.value:
            return member
    raise ConfigError(key, f"expected one of {', '.join(str(m.value) for m in kind)}, got {value!r}")


def field_comments(cls: type | None = None) -> dict[str, str]:
    """{field name: its trailing ``#`` comment} of a dataclass (NodeConfig by default): parameter descriptions."""
    import inspect
    import io
    import tokenize

    source = inspect.getsource(cls or NodeConfig)
    comments: dict[str, str] = {}
    line_field: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.NAME and tok.start[1] == 4 and tok.start[0] not in line_field:
            line_field[tok.start[0]] = tok.string
        elif tok.type == tokenize.COMMENT and tok.start[0] in line_field:
            comments[line_field[tok.start[0]]] = tok.string.lstrip("#").strip()
    return comments


def from_node_params(values: dict[str, Any]) -> NodeConfig:
    """NodeConfig from ROS parameter values: blank list entries dropped, each value coerced to its field.

    A name that is not a NodeConfig field (``use_sim_time``, ``qos_overrides.*``) is a ConfigError:
    the caller passes only the node's own parameters (:func:`own_parameters`).
    """
    from panoimager_ros.core.config_tree import coerce

    hints = typing.get_type_hints(NodeConfig)
    coerced: dict[str, Any] = {}
    for key, value in values.items():
        if key not in hints:
            raise ConfigError(key, f"not a parameter of the panoimager node (its own: {', '.join(sorted(hints))})")
        if isinstance(value, (list, tuple)):
            value = [v for v in value if not (isinstance(v, str) and not v.strip())]
        parse = getattr(hints[key], "parse", None)
        try:
            coerced[key] = parse(value, key) if parse is not None else coerce(value, hints[key])
        except (ValueError, TypeError) as exc:
            raise ConfigError(key, f"cannot use {value!r}: {exc}") from None
    return NodeConfig(**coerced)


# inclusive ranges of the integer fields (also declared as ROS IntegerRange)
INT_RANGES: dict[str, tuple[int, int]] = {
    "num_panoramas": (3, 6), "render_height": (8, 4096), "qos_depth": (1, 100), "arrival_height": (0, 8192),
    "max_decoded_pixels": (1, 1 << 31), "decode_queue": (1, 64),
    "decode_threads": (1, 8),
}


def pipeline_config(cfg: NodeConfig, num_panoramas: int | None = None) -> Any:
    """The validated PipelineConfig of the node's jobs: ``preset`` < ``prior``/``completion`` <
    ``camera_height``/``base_from_camera`` (``frames.*``) < ``pipeline_overrides`` (< ``num_panoramas``,
    a job's panorama count). Blank overrides are ignored.
    """
    from panoimager_ros.core.config import make_config

    frames = [f"frames.camera_height={cfg.camera_height}",
              "frames.base_from_camera=" + ",".join(str(float(v)) for v in cfg.base_from_camera)]
    overrides = frames + [o for o in cfg.pipeline_overrides if o.strip()]
    if num_panoramas is not None:
        overrides.append(f"num_panoramas={num_panoramas}")
    return make_config(cfg.preset, None, overrides, cfg.prior.value, cfg.completion.value)


def check_pipeline_settings(cfg: NodeConfig) -> Any:
    """Build and validate the pipeline config at start (and on a parameter change); a ConfigError
    names the node parameter at fault (``preset``, ``prior`` and ``completion`` are enums already).
    """
    for item in cfg.pipeline_overrides:
        if item.strip() and "=" not in item:
            raise ConfigError("pipeline_overrides", f"expected 'key=value' entries, got {item!r}")
    from panoimager_ros.core.frames_config import FramesConfig

    try:  # the node parameters behind frames.*, named as such
        FramesConfig(camera_height=cfg.camera_height, base_from_camera=tuple(cfg.base_from_camera))
    except ConfigError as exc:
        raise ConfigError(exc.key.removeprefix("frames."), exc.problem) from None
    try:
        return pipeline_config(cfg)
    except ConfigError as exc:
        raise ConfigError("pipeline_overrides", str(exc)) from None


def working_height(cfg: NodeConfig, pipeline_max_height: int) -> int:
    """Rows frames are downscaled to on arrival: ``arrival_height``, or the pipeline's working height."""
    return cfg.arrival_height if cfg.arrival_height > 0 else pipeline_max_height


def root_topic(name: str) -> str:
    """``name`` resolved in the root namespace (``camera/x`` -> ``/camera/x``), as a bag records it."""
    return "/" + name.lstrip("/")


def own_parameters(names: typing.Iterable[str]) -> tuple[list[str], list[str]]:
    """``names`` split into (the node's own parameters, others: ``use_sim_time``, ``qos_overrides.*``...)."""
    fields = typing.get_type_hints(NodeConfig)
    listed = list(names)
    return [n for n in listed if n in fields], [n for n in listed if n not in fields]


def ros_home() -> Path:
    """``$ROS_HOME``, or ``~/.ros`` when unset (as rcl's logging does)."""
    return Path(os.environ.get("ROS_HOME") or "~/.ros").expanduser()


def resolve_output_dir(text: str | Path) -> Path:
    """``output_dir`` with ``$ROS_HOME`` / ``${ROS_HOME}`` and a leading ``~`` expanded (absolute)."""
    raw = str(text)
    for token in ("${ROS_HOME}", "$ROS_HOME"):
        raw = raw.replace(token, str(ros_home()))
    return Path(raw).expanduser().absolute()


def prepare_output_dir(path: str | Path) -> Path:
    """Create ``output_dir`` (expanded, :func:`resolve_output_dir`) and check that the node can write there
    (ConfigError otherwise); returns the absolute folder.
    """
    out = resolve_output_dir(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".panoimager_write_check_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError("output_dir", f"cannot create or write {str(out)!r}: {exc.strerror or exc}") from None
    return out


def load_node_yaml(path: str | Path, node_name: str = "panoimager") -> dict[str, Any]:
    """The ``ros__parameters`` dict of ``node_name`` in a ROS 2 parameter file."""
    import yaml

    data = yaml.safe_load(Path(path).read_text()) or {}
    for key in (node_name, f"/{node_name}", "/**"):
        if key in data and "ros__parameters" in (data[key] or {}):
            return dict(data[key]["ros__parameters"])
    raise ConfigError(str(path), f"no '{node_name}: ros__parameters:' section")
