"""msg_adapters.slam_status: status interpretation for every kind, watchdog timelines, type names."""

from __future__ import annotations

import numpy as np
import pytest

from msg_adapters.errors import AdapterConfigError, MessageError
from msg_adapters.slam_status import (
    DEFAULT_FAILURE_STATES,
    LOST_COVARIANCE,
    FailureReason,
    SlamState,
    SlamStatusType,
    SlamWatchdog,
    interpret_status,
    msg_type_name,
)

# ------------------------------------------------------------------ builders (both families)


def _string(cls_of, text):
    return cls_of("std_msgs/msg/String")(data=text)


def _odometry(cls_of, quat_xyzw=(0.0, 0.0, 0.0, 1.0), cov_diag=0.01):
    c = cls_of
    from msg_adapters._ros import make_header

    odom_cls = c("nav_msgs/msg/Odometry")
    cov = np.zeros(36)
    cov[::7] = cov_diag
    x, y, z, w = quat_xyzw
    pose = c("geometry_msgs/msg/Pose")(position=c("geometry_msgs/msg/Point")(x=1.0, y=2.0, z=0.0),
                                       orientation=c("geometry_msgs/msg/Quaternion")(x=x, y=y, z=z, w=w))
    vec = c("geometry_msgs/msg/Vector3")
    twist = c("geometry_msgs/msg/Twist")(linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0))
    return odom_cls(header=make_header(1.0, "odom", odom_cls), child_frame_id="base_link",
                    pose=c("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=cov),
                    twist=c("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=np.zeros(36)))


def _diagnostics(cls_of, entries):
    """entries: [(name, level int)]; rclpy wants level as bytes, rosbags as int."""
    from msg_adapters._ros import MsgFamily, family_of, make_header

    arr_cls = cls_of("diagnostic_msgs/msg/DiagnosticArray")
    st_cls = cls_of("diagnostic_msgs/msg/DiagnosticStatus")
    as_bytes = family_of(st_cls) is MsgFamily.RCLPY
    statuses = [st_cls(level=bytes([lv]) if as_bytes else lv, name=n, message="", hardware_id="", values=[])
                for n, lv in entries]
    return arr_cls(header=make_header(0.0, "", arr_cls), status=statuses)


# ------------------------------------------------------------------ interpret_status


@pytest.mark.parametrize("state", DEFAULT_FAILURE_STATES)
def test_string_failure_states(family, state):
    assert interpret_status(_string(family, state), SlamStatusType.STRING) is SlamState.FAILED
    assert interpret_status(_string(family, state.lower()), SlamStatusType.STRING) is SlamState.FAILED


def test_string_ok_unknown_and_custom(family):
    assert interpret_status(_string(family, "TRACKING"), SlamStatusType.STRING) is SlamState.OK
    assert interpret_status(_string(family, "  "), SlamStatusType.STRING) is SlamState.UNKNOWN
    custom = ("RELOCALIZING",)
    assert interpret_status(_string(family, "RELOCALIZING"), SlamStatusType.STRING, custom) is SlamState.FAILED
    assert interpret_status(_string(family, "LOST"), SlamStatusType.STRING, custom) is SlamState.OK


def test_bool(family):
    b = family("std_msgs/msg/Bool")
    assert interpret_status(b(data=True), SlamStatusType.BOOL) is SlamState.OK
    assert interpret_status(b(data=False), SlamStatusType.BOOL) is SlamState.FAILED


def test_odometry(family):
    assert interpret_status(_odometry(family), SlamStatusType.ODOMETRY) is SlamState.OK
    null = _odometry(family, quat_xyzw=(0.0, 0.0, 0.0, 0.0))
    assert interpret_status(null, SlamStatusType.ODOMETRY) is SlamState.FAILED
    lost = _odometry(family, cov_diag=LOST_COVARIANCE)
    assert interpret_status(lost, SlamStatusType.ODOMETRY) is SlamState.FAILED
    almost = _odometry(family, cov_diag=LOST_COVARIANCE - 1.0)
    assert interpret_status(almost, SlamStatusType.ODOMETRY) is SlamState.OK


def test_diagnostics(family):
    ok, warn, error, stale = 0, 1, 2, 3
    kind = SlamStatusType.DIAGNOSTICS
    arr = _diagnostics(family, [("rtabmap: status", ok), ("camera: driver", error)])
    assert interpret_status(arr, kind, diagnostic_name="rtabmap: status") is SlamState.OK
    assert interpret_status(arr, kind, diagnostic_name="rtabmap") is SlamState.OK  # substring
    assert interpret_status(arr, kind, diagnostic_name="camera") is SlamState.FAILED
    assert interpret_status(arr, kind) is SlamState.FAILED  # no name: worst of all
    assert interpret_status(arr, kind, diagnostic_name="orb_slam") is SlamState.UNKNOWN
    assert interpret_status(_diagnostics(family, [("slam", stale)]), kind, diagnostic_name="slam") is SlamState.FAILED
    assert interpret_status(_diagnostics(family, [("slam", warn)]), kind, diagnostic_name="slam") is SlamState.OK


def test_wrong_message_for_kind_raises(family):
    with pytest.raises(MessageError, match="odometry"):
        interpret_status(_string(family, "OK"), SlamStatusType.ODOMETRY)


def test_msg_type_name(family, typestore):
    for name in ("sensor_msgs/msg/Image", "nav_msgs/msg/Odometry", "std_msgs/msg/String"):
        cls = family(name)
        assert msg_type_name(cls) == name
    assert msg_type_name(_string(family, "x")) == "std_msgs/msg/String"
    with pytest.raises(MessageError, match="message class"):
        msg_type_name(np.zeros(1))


# ------------------------------------------------------------------ watchdog timelines


def _panoramas(dog, times):
    for t in times:
        dog.on_panorama(t)


def test_watchdog_no_panoramas_never_fails():
    dog = SlamWatchdog(3.0)
    assert not dog.failed(0.0) and not dog.failed(1e6)


def test_watchdog_silent_slam_fails_after_timeout():
    dog = SlamWatchdog(3.0)
    _panoramas(dog, [10.0, 11.0, 12.0])
    assert not dog.failed(12.9)
    assert dog.failed(13.0) and dog.reason(13.0) is FailureReason.SILENT


def test_watchdog_regular_ok_never_fails():
    dog = SlamWatchdog(2.0)
    for k in range(20):
        dog.on_panorama(k * 0.5)
        if k % 2 == 0:
            dog.on_status(SlamState.OK, k * 0.5 + 0.1)
        assert not dog.failed(k * 0.5 + 0.2)


def test_watchdog_ok_then_silence_while_panoramas_arrive():
    dog = SlamWatchdog(2.0)
    dog.on_panorama(0.0)
    dog.on_status(SlamState.OK, 5.0)
    _panoramas(dog, [5.5, 6.0, 7.0])
    assert not dog.failed(6.9)
    assert dog.failed(7.0) and dog.reason(7.0) is FailureReason.SILENT


def test_watchdog_silence_without_new_panoramas_is_not_failure():
    dog = SlamWatchdog(2.0)
    _panoramas(dog, [1.0, 2.0, 3.0])
    dog.on_status(SlamState.OK, 4.0)
    assert not dog.failed(100.0)


def test_watchdog_statuses_but_none_valid():
    dog = SlamWatchdog(2.0)
    for k in range(6):
        dog.on_panorama(float(k))
        dog.on_status(SlamState.UNKNOWN, k + 0.5)
    assert dog.failed(5.6) and dog.reason(5.6) is FailureReason.NO_VALID_STATUS


def test_watchdog_reported_failure_and_recovery():
    dog = SlamWatchdog(10.0)
    dog.on_panorama(0.0)
    dog.on_status(SlamState.OK, 0.5)
    dog.on_status(SlamState.FAILED, 1.0)
    assert dog.failed(1.0) and dog.reason(1.0) is FailureReason.REPORTED
    dog.on_status(SlamState.OK, 2.0)
    assert not dog.failed(2.0)


def test_watchdog_time_going_back_resets():
    dog = SlamWatchdog(1.0)
    _panoramas(dog, [0.0, 5.0])
    assert dog.failed(5.0)
    dog.on_panorama(0.0)  # a looping bag restarts
    assert dog.first_panorama_t == 0.0 and not dog.failed(0.5)


def test_watchdog_bad_timeout():
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(AdapterConfigError, match="config 'slam_timeout_s'"):
            SlamWatchdog(bad)
