"""The ``panoimager`` ROS 2 node: buffers panoramas beside a SLAM stack, refines a map on failure.

Run: ``panoimager_node --ros-args --params-file config/panoimager.yaml`` (or ``ros2 run
panoimager_ros panoimager_node``). The logic lives in :mod:`panoimager_ros.ros.logic`
(ROS-free); this module only wires it to topics, services and a MultiThreadedExecutor:

* image subscriptions (one callback group each, :mod:`panoimager_ros.ros.topics`) only hand
  messages to a decoding thread (:mod:`panoimager_ros.ros.intake`), off the executor;
* services (a reentrant group) answer at once — a job runs in a spawned child process;
* a 2 Hz timer (steady time, so it runs while a bag is paused) publishes ``~/status`` and
  ``/diagnostics`` (named after the node's fully qualified name), checks the trigger/watchdog and
  re-reads the graph for each image topic's type and QoS and the SLAM status topic's QoS;
* the trigger, watchdog and cooldown run on the node's ROS clock: with ``use_sim_time`` a bag
  replayed with ``/clock`` (``panoimager_replay --clock``) drives them;
* parameters are typed and validated (:mod:`panoimager_ros.ros.params`);
* with ``odom_topic`` the robot's ``nav_msgs/Odometry`` is buffered
  (:mod:`panoimager_ros.ros.odom_buffer`) and each job gets it: the map is metric, z up and on the
  odometry frame (pipeline/map_frame.py), and ``world_frame_id -> odom`` goes on ``/tf``
  (:mod:`panoimager_ros.ros.tf_out`, ``publish_tf``);
* every output carries its keyframe's stamp: each pose and Path entry its image's, the cloud and
  poses the last keyframe's, the render that keyframe's in ``camera_frame_id``. Poses are the
  cameras' REP-103 body frames (x forward, y left, z up) in ``world_frame_id``.
"""

from __future__ import annotations

import gc
import json
import sys
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from msg_adapters.image import numpy_to_image
from msg_adapters.pointcloud import xyz_rgb_to_pointcloud2
from msg_adapters.poses import PoseFrame, matrices_to_path, matrices_to_pose_array
from msg_adapters.slam_status import SlamStatusType
from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.errors import PanoImagerError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.core.types import CancelToken, Panorama
from panoimager_ros.core.versions import UnsupportedVersionError, check_versions
from panoimager_ros.geometry.se3 import optical_to_body_pose
from panoimager_ros.ros.config import NodeConfig, check_pipeline_settings, prepare_output_dir, working_height
from panoimager_ros.ros.intake import FrameIntake
from panoimager_ros.ros.job import pipeline_job
from panoimager_ros.ros.job_process import run_in_process
from panoimager_ros.ros.logic import JobOutcome, NodeCore
from panoimager_ros.ros.odom_buffer import OdometryBuffer
from panoimager_ros.ros.params import declare, make_on_set
from panoimager_ros.ros.tf_out import TfOut
from panoimager_ros.ros.topics import ImageTopic, StatusTopic
from panoimager_ros.splat.cpp_ext import ensure_built

MAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
ODOM_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)  # matches reliable publishers too


def run_job_in_child(cfg: NodeConfig, panos: list[Panorama], cancel: CancelToken, progress: Any,
                     out_dir: Path, odometry: OdometryTrack | None = None) -> dict[str, Any]:
    """The node's job, in a spawned child process so the node's GIL stays free for callbacks."""
    partial = out_dir.with_name(out_dir.name + ".partial")
    return run_in_process(pipeline_job, (cfg, panos, out_dir, odometry), cancel, progress, partial_dir=partial)


class PanoImagerNode(Node):
    """The ROS 2 node: topics, services and timers around a NodeCore."""

    def __init__(self, node_name: str = "panoimager", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.cfg = declare(self)  # ConfigError names a bad parameter
        self.cfg.output_dir = str(prepare_output_dir(self.cfg.output_dir))  # $ROS_HOME and ~ expanded
        for key, value in flatten(self.cfg).items():
            self.get_logger().info(f"param {key} = {value!r}")
        logger = self.get_logger()
        self.odom = OdometryBuffer(self.cfg.odom_topic) if self.cfg.odom_topic.strip() else None
        self.core = NodeCore(self.cfg, run_job=lambda p, c, pr, o: run_job_in_child(self.cfg, p, c, pr, o,
                                                                                    self._odometry_track()),
                             on_done=self._publish_outcome, log=logger.info, warn=logger.warning,
                             arrival_height=self._arrival_height(self.cfg), clock=self._ros_seconds)
        self.add_on_set_parameters_callback(make_on_set(self, self._apply_config))
        self._make_publishers()
        self._make_subscriptions()
        services = ReentrantCallbackGroup()
        self.create_service(Trigger, "~/reconstruct", self._srv_reconstruct, callback_group=services)
        self.create_service(Trigger, "~/cancel", self._srv_cancel, callback_group=services)
        self.create_service(Trigger, "~/reset", self._srv_reset, callback_group=services)
        self.create_timer(0.5, self._tick, callback_group=MutuallyExclusiveCallbackGroup(), clock=self._steady)
        self._last_status = ""
        self.tf: TfOut | None = TfOut(self, logger.warning) if self.cfg.publish_tf else None
        self._map_from_odom: tuple[Any, str] | None = None  # the last job's (matrix, odom frame), re-sent on /tf

    def _ros_seconds(self) -> float:
        """The trigger clock: the node's ROS clock (sim time from /clock under use_sim_time), in seconds."""
        return float(self.get_clock().now().nanoseconds) * 1e-9

    # ------------------------------------------------------------ parameters
    @staticmethod
    def _arrival_height(cfg: NodeConfig) -> int:
        return working_height(cfg, check_pipeline_settings(cfg).max_pano_height)

    def _apply_config(self, cfg: NodeConfig) -> None:
        """A validated change of live parameters (node_params.LIVE): used from the next check / job on."""
        cfg.output_dir = self.cfg.output_dir  # read-only; keep the folder expanded at start
        self.cfg = cfg
        self.core.cfg = cfg
        for topic in self.image_topics:
            topic.cfg = cfg
        self.core.buffer.min_rotation_deg = cfg.min_rotation_deg
        self.core.arrival_height = self._arrival_height(cfg)
        self.get_logger().info("parameters changed: " + ", ".join(f"{k}={v!r}" for k, v in flatten(cfg).items()))

    # ------------------------------------------------------------ wiring
    def _make_publishers(self) -> None:
        self.pub_cloud = self.create_publisher(PointCloud2, "~/cloud", MAP_QOS)
        self.pub_poses = self.create_publisher(PoseArray, "~/poses", MAP_QOS)
        self.pub_path = self.create_publisher(PathMsg, "~/path", MAP_QOS)
        self.pub_render = self.create_publisher(Image, "~/rendered/image", MAP_QOS)
        status_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_status = self.create_publisher(String, "~/status", status_qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

    def _make_subscriptions(self) -> None:
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)  # timers that must not wait for /clock
        self.intake = FrameIntake(self.core, self.cfg.decode_queue, self.cfg.decode_threads)
        log = self.get_logger()
        self.image_topics = [ImageTopic(self, t, self.cfg, self.intake, self.core.counters, log.info, log.warning)
                             for t in self.cfg.image_topics]
        self.create_timer(0.5, self._refresh_topics, MutuallyExclusiveCallbackGroup(), clock=self._steady)
        self.status_topic = StatusTopic(self, self.cfg.slam_status_topic, _status_class(self.cfg.slam_status_type),
                                        self.cfg.qos_status, self._on_status, log.info)
        if self.odom is not None:
            self.create_subscription(Odometry, self.cfg.odom_topic, self._on_odom, ODOM_QOS,
                                     callback_group=MutuallyExclusiveCallbackGroup())

    def _on_odom(self, msg: Any) -> None:
        try:
            if self.odom is not None:
                self.odom.add(msg)
        except Exception as exc:  # noqa: BLE001 - a callback must never kill the node
            self.get_logger().error(f"{self.cfg.odom_topic}: {exc}")

    def _odometry_track(self) -> OdometryTrack | None:
        """The odometry received so far (taken as a job starts), or None without odom_topic / samples."""
        try:
            return self.odom.track() if self.odom is not None else None
        except PanoImagerError as exc:
            self.get_logger().warning(f"odom_topic {self.cfg.odom_topic}: not usable: {exc}")
            return None

    def _refresh_topics(self) -> None:
        topics: list[ImageTopic | StatusTopic] = [*self.image_topics, self.status_topic]
        for topic in topics:
            try:
                topic.refresh()
            except Exception as exc:  # noqa: BLE001 - a graph query failing must not stop the others
                self.get_logger().error(f"{topic.topic}: cannot re-read the graph: {exc}")

    def _on_status(self, msg: Any) -> None:
        try:
            self.core.on_status_msg(msg)
        except Exception as exc:  # noqa: BLE001 - a callback must never kill the node
            self.get_logger().error(f"{self.cfg.slam_status_topic}: {exc}")

    # ------------------------------------------------------------ services
    def _srv_reconstruct(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self.core.request_reconstruct()
        self._publish_status()
        return resp

    def _srv_cancel(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self.core.cancel()
        return resp

    def _srv_reset(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self.core.reset()
        self._publish_status()
        return resp

    # ------------------------------------------------------------ outputs
    def _tick(self) -> None:
        try:
            self.core.check_trigger()
        except Exception as exc:  # noqa: BLE001 - nor the timer
            self.get_logger().error(f"trigger check failed: {exc}")
        self._publish_status()
        self._send_map_tf()

    def _tf_out(self) -> TfOut | None:
        """The TF sender while ``publish_tf`` is on (made on first use when switched on at run time)."""
        if not self.cfg.publish_tf:
            return None
        if self.tf is None:
            self.tf = TfOut(self, self.get_logger().warning)
        return self.tf

    def _send_map_tf(self) -> None:
        """``world_frame_id -> odom`` of the last job at the current time (as a localiser's map -> odom)."""
        tf = self._tf_out()
        if tf is None or self._map_from_odom is None:
            return
        matrix, odom_frame = self._map_from_odom
        now = self.get_clock().now().nanoseconds * 1e-9
        try:
            tf.send([(matrix, self.cfg.world_frame_id, odom_frame, now)])
        except Exception as exc:  # noqa: BLE001 - nor a failing transform
            self.get_logger().error(f"/tf: {exc}")

    def _publish_status(self) -> None:
        status = self.core.status_dict()
        status["thinned"] = sum(t.thinner.thinned for t in self.image_topics)  # frames above max_frame_rate
        status["subscriptions"] = {t.topic: t.choice.text() for t in self.image_topics}
        status["subscriptions"][self.status_topic.topic] = self.status_topic.text()
        if self.odom is not None:
            status["odometry"] = {"topic": self.cfg.odom_topic, "samples": len(self.odom),
                                  "rejected": self.odom.rejected}
        status["tf"] = "off" if not self.cfg.publish_tf else (self.tf.mode if self.tf is not None else "none")
        self.pub_status.publish(String(data=json.dumps(status, sort_keys=True)))
        diag = DiagnosticArray()
        diag.header.stamp = self.get_clock().now().to_msg()
        level = _diag_level(status["state"])
        name = self.get_fully_qualified_name()  # /robot1/panoimager: two instances never collide
        diag.status = [DiagnosticStatus(level=level, name=name, message=status["state"], hardware_id=name,
                                        values=[KeyValue(key=k, value=str(v)) for k, v in sorted(status.items())])]
        self.pub_diag.publish(diag)

    def _publish_outcome(self, outcome: JobOutcome) -> None:
        out = outcome.result  # job.pipeline_job's dict: the map frame's cloud and poses, the keyframes' stamps
        frame, camera = self.cfg.world_frame_id, self.cfg.camera_frame_id
        stamps = [float(s) for s in out["stamps"]]
        last, body = max(stamps), PoseFrame.BODY_REP103
        self.pub_cloud.publish(xyz_rgb_to_pointcloud2(out["xyz"], out["rgb"], frame, last))
        self.pub_poses.publish(matrices_to_pose_array(out["poses"], frame, last, frame=body))
        self.pub_path.publish(matrices_to_path(out["poses"], frame, last, stamps=stamps, frame=body))
        self.pub_render.publish(numpy_to_image(out["render"], "rgb8", stamps[-1], camera))
        if out.get("map_from_odom") is not None:
            self._map_from_odom = (out["map_from_odom"], out.get("odom_frame_id") or "odom")
        tf = self._tf_out()
        if tf is not None:  # the render's camera at its keyframe's stamp, then map -> odom
            tf.send([(optical_to_body_pose(out["poses"][-1]), frame, camera, stamps[-1])])
            self._send_map_tf()
        frames = out.get("frames") or {}
        self.get_logger().info(f"job {outcome.job_id}: published {len(out['xyz'])} points, {len(out['poses'])} "
                               f"poses; scale from {frames.get('scale_source', '?')}")
        for warning in frames.get("warnings", []):
            self.get_logger().warning(f"job {outcome.job_id}: {warning}")

    def destroy_node(self) -> None:
        # after SIGINT the context is already shut down: the worker's last log lines cannot go
        # through rosout any more, so they go to stderr
        """Stop the intake and any job, then destroy the node."""
        name = self.get_name()
        self.core.log = lambda text: print(f"[{name}] {text}", file=sys.stderr, flush=True)
        self.intake.stop()
        self.core.shutdown()
        super().destroy_node()


def _status_class(kind: SlamStatusType) -> type:
    if kind is SlamStatusType.BOOL:
        from std_msgs.msg import Bool

        return Bool
    if kind is SlamStatusType.ODOMETRY:
        from nav_msgs.msg import Odometry

        return Odometry
    if kind is SlamStatusType.DIAGNOSTICS:
        return DiagnosticArray
    return String


RCLError = _rclpy_impl.RCLError  # rclpy's C-layer error (rclpy._rclpy_pybind11)


def _diag_level(state: str) -> bytes:
    if state.startswith("failed"):
        return DiagnosticStatus.ERROR
    if state.startswith(("cancelled", "waiting_for_slam", "degraded")):
        return DiagnosticStatus.WARN
    return DiagnosticStatus.OK


def freeze_startup_objects() -> None:
    """Move every object alive after start-up (modules, types, the node) out of the cyclic GC's reach.

    A full collection holds the GIL; on two busy cores it took 100-190 ms, and every callback (services,
    ~/status) waited for it. Frozen objects are never scanned again, so a later full collection only
    walks what was made since (messages, frames).
    """
    gc.collect()
    gc.freeze()


def spin_until_shutdown(executor: MultiThreadedExecutor) -> None:
    """``executor.spin()``, ending quietly when the context is shut down (Ctrl-C, SIGTERM, rclpy.shutdown).

    rclpy's signal handler shuts the context down from another thread; when that lands while the
    executor builds its wait set, rclpy raises an ``RCLError`` ("the given context is not valid")
    rather than ``ExternalShutdownException``. A shutdown is a clean exit either way; an error
    while the context is still valid is a real one and propagates.
    """
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        return
    except RCLError:
        if rclpy.ok():
            raise


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``panoimager_node``: spin until shutdown; one line on a bad parameter or version."""
    try:
        check_versions()
    except UnsupportedVersionError as exc:
        print(f"panoimager_node: error: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=argv if argv is not None else sys.argv)
    node: PanoImagerNode | None = None
    try:
        node = PanoImagerNode()
        node.get_logger().info(ensure_built(node.get_logger().info).line())  # C++ or the PyTorch fallback
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        freeze_startup_objects()
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except PanoImagerError as exc:  # a bad parameter: one line naming it, no traceback
        print(f"panoimager_node: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
