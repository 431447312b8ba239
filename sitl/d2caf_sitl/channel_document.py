"""Reading a channel configuration from a YAML or JSON mapping (a scenario's ``channel`` section,
or the channel broker's ``--config`` file), every problem at once, each with its key path.

Keys are the field names of :class:`~d2caf_sitl.channel_config.ChannelConfig`; ``loss``,
``burst`` and ``tdma`` are mappings of their classes' fields (``burst`` and ``tdma`` may be
null), ``blackouts`` a list of ``{start_s, end_s, nodes}`` with ``nodes`` a list of node ids or
null (every node). The values are given to the classes as the document has them, and the
classes check them (:mod:`d2caf_sitl.channel_config`).

In a scenario the nodes are the vehicles': the TDMA order and the blackouts may name only
their node ids, and every vehicle needs a slot (it could never send without one).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from d2caf.errors import ConfigError
from d2caf.link.frame_config import MAX_ID_BITS
from d2caf.validation import Integer, Node
from d2caf_sitl.channel_config import (
    Blackout,
    ChannelConfig,
    GilbertElliott,
    RangeLoss,
    TdmaSchedule,
)
from d2caf_sitl.checks import build_from
from d2caf_sitl.scenario_bounds import node_ids

__all__ = ["channel_config_from_mapping", "read_channel"]

_NODE = Integer(at_least=0, at_most=node_ids(MAX_ID_BITS)[1])
"""A node id as the channel model takes it (0 too: the model numbers nodes from 0), at any id
width (a scenario holds its vehicles' to its own, :mod:`d2caf_sitl.scenario_bounds`)."""


def channel_config_from_mapping(
    document: Mapping[str, Any], where: str = "channel"
) -> ChannelConfig:
    """A :class:`ChannelConfig` from a YAML/JSON mapping; a :class:`ConfigError` listing every
    problem, a line each, that starts with ``where`` (a file name) and the key path."""
    root = Node.root(document, source=where)
    config = read_channel(root)
    root.problems.raise_if_any(ConfigError)
    assert config is not None
    return config


def read_channel(node: Node, nodes: Mapping[int, str] | None = None) -> ChannelConfig | None:
    """The channel configuration at ``node`` (absent: the default one), its problems reported
    on ``node``; ``None`` if it has any. With ``nodes`` (node id -> vehicle name), the TDMA
    order and the blackouts name only those nodes, and every one of them has a slot."""
    known = [f.name for f in fields(ChannelConfig)]
    node.mapping(known=known, noun="key of the channel")
    if not isinstance(node.value, Mapping):
        return ChannelConfig() if not node.given else None
    before = len(node.problems)
    values: dict[str, Any] = {
        key: node[key].value for key in known if node[key].given and key not in _PARTS
    }
    if node["loss"].given:
        values["loss"] = build_from(node["loss"], RangeLoss)
    if node["burst"].given:
        values["burst"] = build_from(node["burst"], GilbertElliott)
    if node["tdma"].given:
        values["tdma"] = _tdma(node["tdma"], nodes)
    if node["blackouts"].given:
        values["blackouts"] = [_blackout(item, nodes) for item in node["blackouts"].elements()]
    if len(node.problems) != before:
        _check_alone(node, values)
        return None
    with node.collect(ConfigError):
        return ChannelConfig(**values)
    return None


_PARTS = ("loss", "burst", "tdma", "blackouts")


def _check_alone(node: Node, values: Mapping[str, Any]) -> None:
    """Check the plain fields even when a part is wrong, so that their problems come too."""
    plain = {key: value for key, value in values.items() if key not in _PARTS}
    with node.collect(ConfigError):
        ChannelConfig(**plain)


def _node_ids(node: Node, nodes: Mapping[int, str] | None) -> list[int] | None:
    """The node ids of the (non-empty) list at ``node``, each a node of ``nodes`` if given;
    ``None`` if any is wrong (reported)."""
    before = len(node.problems)
    ids: list[int] = []
    for item in node.elements(min_items=1):
        node_id = item.read(_NODE)
        if len(node.problems) == before and nodes is not None and node_id not in nodes:
            known = ", ".join(f"{n} ({name})" for n, name in sorted(nodes.items()))
            item.fail(f"expected the node id of a vehicle ({known}), got {node_id}")
        ids.append(node_id)
    return ids if len(node.problems) == before else None


def _tdma(node: Node, nodes: Mapping[int, str] | None) -> TdmaSchedule | None:
    node.mapping(known=[f.name for f in fields(TdmaSchedule)])
    order_node = node["order"]
    before = len(node.problems)
    order = _node_ids(order_node, nodes) if order_node.given else None
    if order is not None and nodes is not None:
        silent = [f"{name} (node {n})" for n, name in sorted(nodes.items()) if n not in order]
        if silent:
            order_node.fail(
                f"expected a slot for every vehicle (one that has none can never send),"
                f" got none for {', '.join(silent)}"
            )
    fine = len(node.problems) == before
    # a wrong order still lets the slot and the guard be checked, with a placeholder order
    given = {"order": tuple(order) if fine and order else (0,)} if order_node.given else {}
    schedule = build_from(node, TdmaSchedule, **given)
    return schedule if fine else None


def _blackout(node: Node, nodes: Mapping[int, str] | None) -> Blackout | None:
    node.mapping(known=[f.name for f in fields(Blackout)])
    nodes_node = node["nodes"]
    if not nodes_node.given:
        return build_from(node, Blackout)
    before = len(node.problems)
    ids = _node_ids(nodes_node, nodes)
    blackout = build_from(node, Blackout, nodes=frozenset(ids or {0}))
    return blackout if len(node.problems) == before else None
