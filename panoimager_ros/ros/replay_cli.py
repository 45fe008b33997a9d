"""``panoimager_replay``: replay a rosbag2 bag (mcap or sqlite3) onto ROS 2 topics.

panoimager_replay BAG [--topics ...] [--rate R] [--loop] [--start-offset S] [--clock] [--list]
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from msg_adapters.errors import MessageError
from panoimager_ros.cli_checks import OneLineParser, install_signal_handlers
from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.ros.replay_checks import publishable_topics
from panoimager_ros.ros.replay_publish import replay_to_ros
from panoimager_ros.ros.replay_reader import BagReplayer, ReplayConfig


def parse_args(argv: Sequence[str] | None = None) -> tuple[Path, ReplayConfig, bool]:
    """CLI arguments -> (bag path, config, list_only)."""
    p = OneLineParser(prog="panoimager_replay", description="Replay a rosbag2 bag (mcap / sqlite3).")
    p.add_argument("bag", help="bag directory, .mcap or .db3 file")
    p.add_argument("--topics", nargs="+", default=[], help="topics to replay (default: all)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor; 0 = as fast as possible")
    p.add_argument("--loop", action="store_true", help="replay forever")
    p.add_argument("--start-offset", type=float, default=0.0, help="seconds to skip from the bag start")
    p.add_argument("--clock", action="store_true", help="publish /clock (rosgraph_msgs/msg/Clock)")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SEC",
                   help="wait up to SEC for every topic to have a subscriber before publishing")
    p.add_argument("--qos-depth", type=int, default=100, help="reliable keep-last depth")
    p.add_argument("--progress", type=float, default=2.0, metavar="SEC", help="seconds between progress lines")
    p.add_argument("--list", action="store_true", help="print the topics and exit")
    a = p.parse_args(argv)
    cfg = ReplayConfig(topics=tuple(a.topics), rate=a.rate, loop=a.loop, start_offset_s=a.start_offset,
                       publish_clock=a.clock, wait_for_subscribers_s=a.wait_for_subscribers,
                       qos_depth=a.qos_depth, progress_every_s=a.progress)
    return Path(a.bag), cfg, a.list


def main(argv: Sequence[str] | None = None) -> int:
    """``panoimager_replay BAG [--topics ...] [--rate R] [--loop] [--start-offset S] [--clock]``."""
    bag, cfg, list_only = parse_args(argv)
    try:
        replayer = BagReplayer(bag, cfg).open()
    except (InputError, ConfigError) as exc:
        print(f"panoimager_replay: {exc}", file=sys.stderr)
        return 2
    with replayer:
        if list_only:
            for topic, msgtype in sorted(replayer.topics.items()):
                print(f"{topic}\t{msgtype}")
            return 0
        ok, skipped = publishable_topics(replayer.topics)
        if not ok:
            print(f"panoimager_replay: bag '{replayer.path}': no topic can be published ({'; '.join(skipped)})",
                  file=sys.stderr)
            return 2
        for reason in skipped:
            print(f"[panoimager_replay] skipping {reason}", flush=True)
        return _run_ros(replayer)


def _stop_on_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGINT/SIGTERM set ``stop``, so the replay loop ends between messages; a second one interrupts hard.

    rclpy's own SIGINT handler is not used: it shuts the context down at once, and a publish then in
    flight fails with an RCLError traceback. Returns a function that restores the previous handlers.
    """

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    return install_signal_handlers({signal.SIGINT: on_signal, signal.SIGTERM: on_signal})


def _run_ros(replayer: BagReplayer) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    restore = _stop_on_signals(stop)
    node = None
    count = 0
    try:
        node = rclpy.create_node("panoimager_replay")
        print(f"[panoimager_replay] {replayer.path}: {len(replayer.topics)} topics, "
              f"{replayer.message_count()} messages, rate {replayer.config.rate}", flush=True)
        count = replay_to_ros(node, replayer, stop=stop, log=lambda s: print(s, flush=True))
        print(f"[panoimager_replay] {'interrupted' if stop.is_set() else 'done'}: {count} messages published",
              flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("[panoimager_replay] interrupted", flush=True)
    except (InputError, MessageError) as exc:
        print(f"panoimager_replay: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        restore()
    return 0


if __name__ == "__main__":
    sys.exit(main())
