"""What ``panoimager_replay`` may publish: valid ROS 2 topic names and known message types only.

ROS-free, so that a bag is checked before rclpy starts: a bad topic name or an unknown type is a
one-line message, never an rclpy exception, and a type name is never imported to find out
(:func:`msg_adapters._ros.known_message_type`).
"""

from __future__ import annotations

import re

MAX_TOPIC_LENGTH = 247  # rmw's limit for a fully qualified topic name (255 minus the DDS "rt" prefix)
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # one path token of a topic name


def topic_name_problem(topic: str) -> str | None:
    """None for a valid fully qualified ROS 2 topic name (as bags record them), else why not."""
    if not topic.startswith("/"):
        return "must start with '/'"
    if topic == "/" or topic.endswith("/"):
        return "must not end with '/'"
    if len(topic) > MAX_TOPIC_LENGTH:
        return f"must be at most {MAX_TOPIC_LENGTH} characters"
    for token in topic[1:].split("/"):
        if not token:
            return "must not contain '//'"
        if not _TOKEN.fullmatch(token):
            bad = next((c for c in token if not (c.isascii() and (c.isalnum() or c == "_"))), None)
            return (f"must contain only letters, digits, '_' and '/' (found {bad!r})" if bad is not None
                    else f"token {token!r} must not start with a digit")
    return None


def message_type_problem(msgtype: str) -> str | None:
    """None for a known ROS 2 message type (nothing imported), else why not."""
    from msg_adapters._ros import MSG_TYPE_RE, known_message_type

    if not MSG_TYPE_RE.fullmatch(msgtype):
        return f"type {msgtype!r} is not of the form pkg/msg/Name"
    if not known_message_type(msgtype):
        return f"type {msgtype} is not a known ROS 2 message type"
    return None


def publishable_topics(topics: dict[str, str]) -> tuple[dict[str, str], list[str]]:
    """Split ``{topic: msgtype}`` into the publishable ones and one reason per skipped topic."""
    ok: dict[str, str] = {}
    skipped: list[str] = []
    for topic, msgtype in sorted(topics.items()):
        problem = topic_name_problem(topic)
        problem = f"topic name {problem}" if problem else message_type_problem(msgtype)
        if problem is None:
            ok[topic] = msgtype
        else:
            skipped.append(f"{topic!r}: {problem}")
    return ok, skipped
