"""A streaming run keeps to itself (panoimager_ros/eval/node_stream_graph.py): free domains, graph watch."""

from __future__ import annotations

import os
import random

import pytest

from panoimager_ros.eval import node_stream_graph as g

rclpy = pytest.importorskip("rclpy")


class _FakeNode:
    def __init__(self, names: list[str], publishers: int) -> None:
        self.names, self.publishers = names, publishers

    def get_node_names_and_namespaces(self) -> list[tuple[str, str]]:
        return [(n, "/") for n in self.names]

    def count_publishers(self, topic: str) -> int:
        assert topic == "/bench_1/pano"
        return self.publishers


def _watch() -> g.GraphWatch:
    return g.GraphWatch(frozenset({"pano_bench_1", "pano_bench_probe", "pano_bench_camera"}), "/bench_1/pano")


def test_a_watch_with_only_its_own_nodes_is_isolated():
    w = _watch()
    w.sample(_FakeNode(["pano_bench_1", "pano_bench_probe", "pano_bench_camera"], 1))
    assert w.isolated and w.summary()["foreign_nodes"] == []


def test_a_foreign_node_or_a_second_publisher_breaks_isolation():
    w = _watch()
    w.sample(_FakeNode(["pano_bench_1", "pano_bench"], 1))  # another session's node on the domain
    assert not w.isolated and w.summary()["foreign_nodes"] == ["pano_bench"]
    w = _watch()
    w.sample(_FakeNode(["pano_bench_1"], 2))  # a second camera on this run's topic
    assert not w.isolated and w.summary()["max_image_publishers"] == 2


def test_a_watch_that_never_sampled_is_not_isolated():
    assert not _watch().isolated


def test_pick_domain_skips_busy_domains(monkeypatch):
    seen: list[int] = []

    def fake(domain: int, wait_s: float) -> list[str]:
        seen.append(domain)
        return ["/other"] if len(seen) < 3 else []

    monkeypatch.setattr(g, "domain_participants", fake)
    d = g.pick_domain(random.Random(0), tries=5, wait_s=0.0)
    assert d == seen[-1] and len(seen) == 3 and len(set(seen)) == 3
    assert all(g.DOMAIN_RANGE[0] <= x <= g.DOMAIN_RANGE[1] for x in seen)
    monkeypatch.setattr(g, "domain_participants", lambda d, w: ["/other"])
    with pytest.raises(RuntimeError, match="no free DDS domain in 2 tries"):
        g.pick_domain(random.Random(0), tries=2, wait_s=0.0)


def test_domain_participants_sees_a_real_node_on_its_domain_only(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_LOG_DIR", "/tmp/panoimager_test_ros_log")
    domain = random.randint(205, 230)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        other = rclpy.create_node("someone_else", context=ctx)
        assert "/someone_else" in g.domain_participants(domain, wait_s=3.0)
        assert "/someone_else" not in g.domain_participants(domain + 1, wait_s=1.0)
        other.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
