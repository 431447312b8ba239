"""The built-in message sets, compiled once per process from the shipped specs.

The d2caf set comes at two id widths, from the one spec (``d2caf.yaml``): ``d2caf``, whose id
fields carry 6-bit instance ids (0..62, 63 being a frame header's broadcast), and ``d2caf-wide``,
7-bit ones (0..126) for squads beyond 62 instances. The wide set is the same messages with
wider id fields (:data:`ID_FIELDS`) and squad sizes (:data:`SQUAD_SIZE_FIELDS`): same set name
and message names (``d2caf.Status`` whatever the width, so nothing above the codecs changes),
another fingerprint, so that an instance of one width refuses the other's frames. One spec
rather than a second file: the messages change often and a copy would drift from them.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, MutableMapping, Sequence
from functools import cache
from typing import Any, Final

import yaml

from d2caf.errors import SpecError
from d2caf.link.frame_config import ID_BITS, MAX_ID_BITS, broadcast_id
from d2caf.yamlfile import read_yaml
from d2caf_codecs.compact import MessageSet
from d2caf_codecs.compact.spec import SetSpec, parse_spec, read_spec_file
from d2caf_specs import spec_path

__all__ = [
    "ID_FIELDS",
    "SQUAD_SIZE_FIELDS",
    "WIDE_ID_BITS",
    "SquadMessageSet",
    "d2caf_message_set",
    "d2caf_message_set_of_width",
    "d2caf_wide_message_set",
]

WIDE_ID_BITS: Final = 7
"""The id width of ``d2caf-wide``: the narrowest that carries 100 vehicles and their gateways."""

ID_FIELDS: Final = (
    ("TaskId", "creator"),
    ("Status", "sender"),
    ("TaskUpdate", "vehicle"),
    ("Sync", "sender"),
    ("CbbaWinners", "winners", "winner"),
    ("Reservation", "vehicle"),
)
"""Every field of the d2caf set that carries an instance or vehicle id (message, field path):
``max`` all ones of the id width (the broadcast id, as ``max: 63`` at 6 bits)."""

SQUAD_SIZE_FIELDS: Final = (("Status", "squad_size"), ("Sync", "squad_size"))
"""Every field that carries a number of squad members: ``max`` ``2**id_bits``."""


class SquadMessageSet(MessageSet):
    """The d2caf message set at one id width (:attr:`id_bits`), which a
    :class:`~d2caf.link.frames.FrameCodec` holds its frame configuration's to."""

    def __init__(self, spec: SetSpec, id_bits: int) -> None:
        super().__init__(spec)
        self.id_bits = id_bits


@cache
def d2caf_message_set() -> SquadMessageSet:
    """The d2caf squad message set (``d2caf.Status``, ``d2caf.Task``, ...), 6-bit ids."""
    return SquadMessageSet(read_spec_file(spec_path("d2caf.yaml")), ID_BITS)


@cache
def d2caf_wide_message_set() -> SquadMessageSet:
    """The d2caf set with 7-bit ids (``d2caf-wide``): squads of up to 126 instances."""
    return d2caf_message_set_of_width(WIDE_ID_BITS)


@cache
def d2caf_message_set_of_width(id_bits: int) -> SquadMessageSet:
    """The d2caf set whose id fields carry ``id_bits``-bit ids (6: :func:`d2caf_message_set`).

    A message's ``max_bytes`` grows only where its wider id fields need it."""
    if isinstance(id_bits, bool) or not isinstance(id_bits, int):
        raise SpecError(f"id_bits: expected a whole number, got {id_bits!r}")
    if not ID_BITS <= id_bits <= MAX_ID_BITS:
        raise SpecError(f"id_bits: {id_bits} is not in {ID_BITS}..{MAX_ID_BITS}")
    if id_bits == ID_BITS:
        return d2caf_message_set()
    path = spec_path("d2caf.yaml")
    document = copy.deepcopy(read_yaml(path, SpecError))
    messages = {message["name"]: message for message in document["messages"]}
    for where in ID_FIELDS:
        _field(messages, where, path)["max"] = broadcast_id(id_bits)
    for where in SQUAD_SIZE_FIELDS:
        _field(messages, where, path)["max"] = 1 << id_bits
    source = f"{path} (id_bits {id_bits})"
    limits = {name: message.pop("max_bytes", None) for name, message in messages.items()}
    unbounded = MessageSet(parse_spec(yaml.safe_dump(document, sort_keys=False), source))
    for name, limit in limits.items():
        if limit is not None:
            # the limit grows only where the wider ids need it
            needed = (unbounded[name].max_bits + 7) // 8
            messages[name]["max_bytes"] = max(limit, needed)
    text = yaml.safe_dump(document, sort_keys=False)
    return SquadMessageSet(parse_spec(text, source), id_bits)


def _fields_of(node: Mapping[str, Any]) -> Sequence[MutableMapping[str, Any]]:
    """The fields under a message, an inline message field or an array of inline messages."""
    if "items" in node:
        node = node["items"]
    fields: Sequence[MutableMapping[str, Any]] = node.get("fields", ())
    return fields


def _field(
    messages: Mapping[str, Mapping[str, Any]], where: Sequence[str], path: object
) -> MutableMapping[str, Any]:
    """The field at ``where`` (a message name, then field names), or ``SpecError``."""
    node: Mapping[str, Any] | None = messages.get(where[0])
    for name in where[1:]:
        found = [f for f in _fields_of(node or {}) if f.get("name") == name]
        node = found[0] if found else None
    if node is None or node.get("kind") != "uint":
        raise SpecError(f"{path}: {'.'.join(where)}: no such unsigned field (an id field)")
    return node  # type: ignore[return-value]
