"""The simulator's reads of the ROS graph, as plain data for :class:`escort_sim.ros.membership.Roster`.

rclpy has no graph-change callback: the node polls these every ``graph_period`` (and when a
command subscription loses a publisher). A SIGKILLed process stays in the graph for the DDS
participant lease (~20 s), which is why leaving is also decided by the roster's watchdog.
"""

from __future__ import annotations

from typing import Sequence

from escort_msgs_py import topics


def _gids(infos) -> set[bytes]:
    return {bytes(i.endpoint_gid) for i in infos}


def command_publishers(node) -> dict[int, dict[str, set[bytes]]]:
    """escort id -> {relative command topic -> publisher gids}, for every id with a publisher
    on ``/escort_<k>/cmd_vel`` or ``cmd_vel_stamped`` (the roster's graph snapshot)."""
    seen: dict[int, dict[str, set[bytes]]] = {}
    for name, _types in node.get_topic_names_and_types():
        parsed = topics.parse_escort_topic(name)
        if parsed is None or parsed[1] not in topics.ESCORT_PUBLISHED:
            continue
        gids = _gids(node.get_publishers_info_by_topic(name))
        if gids:
            seen.setdefault(parsed[0], {})[parsed[1]] = gids
    return seen


def scan_subscriptions(node, k: int) -> set[bytes]:
    """The gids of every subscription to escort ``k``'s scan topics."""
    out: set[bytes] = set()
    for rel in topics.SCAN_TOPICS:
        out |= _gids(node.get_subscriptions_info_by_topic(topics.escort_topic(k, rel)))
    return out


def escort_matched(node, cmd_subs: Sequence, scan_pubs: Sequence, k: int, stale_sub_gids: set) -> bool:
    """Escort ``k`` can be added without losing its first triple: a command subscription sees
    its publisher, and each scan publisher is matched to every subscription the graph shows,
    at least one of them not a leftover of a dead instance (``stale_sub_gids``)."""
    if not any(sub.get_publisher_count() > 0 for sub in cmd_subs):
        return False
    for pub, rel in zip(scan_pubs, topics.SCAN_TOPICS):
        infos = node.get_subscriptions_info_by_topic(topics.escort_topic(k, rel))
        fresh = _gids(infos) - stale_sub_gids
        if not fresh or pub.get_subscription_count() < len(infos):
            return False
    return True
