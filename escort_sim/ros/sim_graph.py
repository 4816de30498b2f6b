"""The simulator's reads of the ROS graph, as plain data for :class:`escort_sim.ros.membership.Roster`.

rclpy has no graph-change callback: the node polls these every ``graph_period`` (and when a
command subscription loses a publisher). A SIGKILLed process stays in the graph for the DDS
participant lease (~20 s), which is why leaving is also decided by the roster's watchdog.

An endpoint's gid (16 bytes with Fast DDS) is its DDS GUID: the first :data:`PARTICIPANT_PREFIX`
bytes name the participant (one per process), so the escort's scan subscriptions are recognised
as those of the instance that owns its command publisher.
"""

from __future__ import annotations

from typing import Iterable, Sequence

from escort_msgs_py import topics
from escort_sim.ros.membership import Endpoint

PARTICIPANT_PREFIX = 12
"""Bytes of an endpoint gid that identify its DDS participant (the GUID prefix)."""


def _gids(infos) -> set[bytes]:
    return {bytes(i.endpoint_gid) for i in infos}


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
"""rmw's placeholder while an endpoint's node is not (or no longer) known to discovery."""


def node_fqn(info) -> str:
    """The endpoint's node as ``/ns/name``; "" while discovery does not know it (the endpoint of
    a node being created or destroyed)."""
    if info.node_name == UNKNOWN_NODE:
        return ""
    ns = info.node_namespace.rstrip("/")
    return f"{ns}/{info.node_name}"


def command_publishers(node) -> dict[int, dict[str, list[Endpoint]]]:
    """escort id -> {relative command topic -> its publishers (gid, node)}, for every id with a
    publisher on ``/escort_<k>/cmd_vel`` or ``cmd_vel_stamped`` (the roster's graph snapshot)."""
    seen: dict[int, dict[str, list[Endpoint]]] = {}
    for name, _types in node.get_topic_names_and_types():
        parsed = topics.parse_escort_topic(name)
        if parsed is None or parsed[1] not in topics.ESCORT_PUBLISHED:
            continue
        eps = [Endpoint(bytes(i.endpoint_gid), node_fqn(i)) for i in node.get_publishers_info_by_topic(name)]
        if eps:
            seen.setdefault(parsed[0], {})[parsed[1]] = eps
    return seen


def escort_matched(node, cmd_subs: Sequence, scan_pubs: Sequence, k: int, owner_gids: Iterable[bytes]) -> bool:
    """Escort ``k`` can be added without losing its first triple: a command subscription sees
    its publisher, and for each scan topic the owning instance (the participant of
    ``owner_gids``) has a subscription and our scan publisher is matched to every subscription
    the graph shows."""
    if not any(sub.get_publisher_count() > 0 for sub in cmd_subs):
        return False
    owners = {bytes(g)[:PARTICIPANT_PREFIX] for g in owner_gids}
    for pub, rel in zip(scan_pubs, topics.SCAN_TOPICS):
        infos = node.get_subscriptions_info_by_topic(topics.escort_topic(k, rel))
        if not any(g[:PARTICIPANT_PREFIX] in owners for g in _gids(infos)):
            return False
        if pub.get_subscription_count() < len(infos):
            return False
    return True
