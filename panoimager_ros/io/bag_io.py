"""The one way this package opens and writes rosbag2 bags: rosbags with the ROS 2 Jazzy typestore.

Readers use the Jazzy types for bags that carry no message definitions (sqlite3 bags of older
recorders); writers serialise with them. Both the CLI's input reader (inputs.py) and the
replayer (ros/replay_reader.py) open bags through :func:`open_bag`, so they accept the same bags and refuse
the others with the same one-line error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from panoimager_ros.core.errors import InputError


def typestore() -> Any:
    """A fresh rosbags typestore of ROS 2 Jazzy (fresh: a caller may register types on it)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def open_bag(path: str | Path, input_name: str | None = None) -> Any:
    """An opened ``rosbags.highlevel.AnyReader`` of the bag at ``path`` (close it when done).

    An unreadable bag raises InputError naming ``input_name`` (default: the path).
    """
    from rosbags.highlevel import AnyReader

    p = Path(path)
    reader = AnyReader([p], default_typestore=typestore())
    try:
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for broken bags
        raise InputError(input_name or str(p), f"could not open as a rosbag2 bag (empty or truncated?): {exc}") from exc
    return reader
