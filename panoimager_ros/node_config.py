"""Configuration of the ROS 2 node (ROS-free, so it is tested without rclpy).

The node declares one ROS parameter per field below, reads
``config/panoimager.yaml`` (``panoimager: ros__parameters:``), accepts ``-p``
overrides, and logs every resolved value at start. Pipeline settings beyond
these go through ``pipeline_overrides`` as ``key=value`` strings, exactly like
the CLI's ``--set``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from panoimager_ros.errors import ConfigError


class TriggerPolicy(enum.Enum):
    ON_FAILURE = "on_failure"  # run a job when SLAM reports failure / stays silent
    MANUAL = "manual"  # run only when ~/reconstruct is called


class ImageQos(enum.IntEnum):
    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2


@dataclass
class NodeConfig:
    image_topics: list[str] = field(default_factory=lambda: ["/camera/pano/image_raw"])  # ERP panorama topics
    compressed: str = "auto"  # "auto" (by the topic's type), "true" (CompressedImage) or "false" (Image)
    slam_status_topic: str = "/slam/status"  # SLAM health topic
    slam_status_type: str = "string"  # string | bool | odometry | diagnostics
    slam_failure_states: list[str] = field(default_factory=lambda: ["NOT_INITIALIZED", "INITIALIZING", "LOST"])  # for "string"
    slam_diagnostic_name: str = ""  # status name to watch for "diagnostics" ("" = any)
    slam_init_timeout: float = 10.0  # s without an OK status while panoramas arrive counts as failure (0 = off)
    num_panoramas: int = 4  # keyframes buffered and used per job (3-6)
    min_rotation_deg: float = 20.0  # minimum yaw between kept frames (unless parallax shows a new viewpoint)
    trigger_policy: TriggerPolicy = TriggerPolicy.ON_FAILURE  # on_failure | manual
    cooldown_s: float = 30.0  # minimum time between automatic jobs
    output_dir: str = "panoimager_out"  # jobs are written to output_dir/job_N/
    world_frame_id: str = "panoimager_map"  # frame of the published map
    preset: str = "fast"  # fast | default | quality
    prior: str = "classical"  # classical | da3 | vggt | oracle
    completion: str = "warp_inpaint"  # warp_inpaint | diffusion | none
    qos_image: ImageQos = ImageQos.SYSTEM_DEFAULT  # 0 system default (sensor data), 1 reliable, 2 best effort
    pipeline_overrides: list[str] = field(default_factory=list)  # extra "key=value" pipeline settings
    render_height: int = 256  # height of the ERP render published on ~/rendered/image

    def __post_init__(self) -> None:
        if not 3 <= self.num_panoramas <= 6:
            raise ConfigError("num_panoramas", f"must be 3-6, got {self.num_panoramas}")
        if self.slam_status_type not in ("string", "bool", "odometry", "diagnostics"):
            raise ConfigError("slam_status_type", f"expected string|bool|odometry|diagnostics, got {self.slam_status_type!r}")
        if self.compressed not in ("auto", "true", "false"):
            raise ConfigError("compressed", f"expected auto|true|false, got {self.compressed!r}")
        for key in ("slam_init_timeout", "cooldown_s", "min_rotation_deg"):
            value = getattr(self, key)
            if not (value >= 0 and math.isfinite(value)):
                raise ConfigError(key, f"must be a finite number >= 0, got {value}")
        if not self.image_topics:
            raise ConfigError("image_topics", "needs at least one topic")
        if self.render_height < 8:
            raise ConfigError("render_height", f"must be >= 8, got {self.render_height}")


def load_node_yaml(path: str | Path, node_name: str = "panoimager") -> dict[str, Any]:
    """The ``ros__parameters`` dict of ``node_name`` in a ROS 2 parameter file."""
    import yaml

    data = yaml.safe_load(Path(path).read_text()) or {}
    for key in (node_name, f"/{node_name}", "/**"):
        if key in data and "ros__parameters" in (data[key] or {}):
            return dict(data[key]["ros__parameters"])
    raise ConfigError(str(path), f"no '{node_name}: ros__parameters:' section")
