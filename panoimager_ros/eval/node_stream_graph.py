"""Keep a streaming benchmark run to itself: a DDS domain nobody else uses, and a check of the graph.

Two runs of :mod:`panoimager_ros.eval.node_stream` on one host and one DDS domain see each other
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` keeps them off the network, not off each other): each
node then decodes both cameras' frames and each probe may read the other node's ``~/status``.
That looks exactly like a slow node (services over 100 ms, reach 0.7-0.8; BENCHMARKS.md, the node
on real streams). So a run picks a domain on which discovery finds no participant
(:func:`pick_domain`), gives its node and topic names of its own (``StreamConfig.run_id``), and
records every foreign node and every extra image publisher it sees during the run
(:class:`GraphWatch`); a run that saw any is reported as not isolated.
"""

from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass, field
from typing import Any

DOMAIN_RANGE = (1, 99)  # domains a benchmark run may take (the suite's node tests use 100-200)
DISCOVERY_WAIT_S = 1.5  # how long an empty domain is watched before it is taken


def domain_participants(domain: int, wait_s: float = DISCOVERY_WAIT_S) -> list[str]:
    """Fully qualified names of the nodes discovery finds on ``domain`` within ``wait_s`` seconds."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("pano_bench_domain_check", context=ctx)
        time.sleep(wait_s)
        names = [f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()
                 if n != node.get_name()]
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return sorted(names)


def pick_domain(rng: random.Random | None = None, tries: int = 8, wait_s: float = DISCOVERY_WAIT_S) -> int:
    """A domain of DOMAIN_RANGE on which no node is discovered; RuntimeError after ``tries`` busy ones."""
    rng = rng or random.Random()
    busy: dict[int, list[str]] = {}
    for domain in rng.sample(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1), tries):
        found = domain_participants(domain, wait_s)
        if not found:
            return domain
        busy[domain] = found
    raise RuntimeError(f"no free DDS domain in {tries} tries (busy: {busy})")


@dataclass
class GraphWatch:
    """What a run saw of the DDS graph besides its own node, probe and camera."""

    own_nodes: frozenset[str]  # names of this run's nodes (node, probe, camera)
    topic: str  # this run's image topic
    foreign_nodes: set[str] = field(default_factory=set)  # names of any other node seen on the domain
    max_image_publishers: int = 0  # most publishers seen at once on this run's image topic
    samples: int = 0  # graph samples taken
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def sample(self, node: Any) -> None:
        """Look at the graph once through ``node`` (an rclpy node of the run's probe)."""
        names = {n for n, _ns in node.get_node_names_and_namespaces()}
        publishers = node.count_publishers(self.topic)
        with self._lock:
            self.foreign_nodes |= names - self.own_nodes
            self.max_image_publishers = max(self.max_image_publishers, publishers)
            self.samples += 1

    @property
    def isolated(self) -> bool:
        """True when the run saw nobody else: no foreign node, at most one image publisher."""
        return self.samples > 0 and not self.foreign_nodes and self.max_image_publishers <= 1

    def summary(self) -> dict[str, Any]:
        """JSON-ready: isolated, the foreign nodes, the most image publishers seen, the samples."""
        with self._lock:
            return {"isolated": self.isolated, "foreign_nodes": sorted(self.foreign_nodes),
                    "max_image_publishers": self.max_image_publishers, "graph_samples": self.samples}
