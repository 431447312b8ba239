"""What an acoustic channel is configured with: the modem rate, loss models, TDMA, blackouts.

Every class checks its fields on construction and raises :class:`~d2caf.errors.ConfigError`
whose message starts with the field's name (``slot_s: must be a positive number, got 0``), so
that a loader can prefix its key path. The model that uses them is
:class:`d2caf_sitl.channel.AcousticChannel`; reading them from a YAML mapping is
:mod:`d2caf_sitl.channel_document`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

from d2caf.errors import ConfigError, TransportError
from d2caf.link.frame_config import MAX_ID_BITS, broadcast_id
from d2caf.validation import Boolean, Integer, Kind, ListOf, Real, show
from d2caf_sitl.checks import check_fields

__all__ = [
    "MICROMODEM_RATES",
    "Blackout",
    "ChannelConfig",
    "GilbertElliott",
    "ModemRate",
    "RangeLoss",
    "TdmaSchedule",
]


_POSITIVE = Real(above=0.0)
_NOT_NEGATIVE = Real(at_least=0.0)
_PROBABILITY = Real(at_least=0.0, at_most=1.0)
_NODE = Integer(at_least=0, at_most=broadcast_id(MAX_ID_BITS) - 1)
"""A node id: a frame header's source id, at any id width (all ones is broadcast)."""


def _require(condition: bool, name: str, what: str, value: object) -> None:
    # Messages start with the field name so that a loader can prefix its key path.
    if not condition:
        raise ConfigError(f"{name}: expected {what}, got {show(value)}")


# --------------------------------------------------------------------------- modem rates


@dataclass(frozen=True)
class ModemRate:
    """One modem packet rate: burst bit rate, frame size and frames per packet.

    ``bitrate_bps`` is the burst rate (user bits over the packet's duration), so air time is
    ``bits / bitrate_bps`` with no separate preamble. ``frames_per_packet`` is informational
    (a frame builder's budget): the channel sends one frame per transmission.
    """

    rate: int
    bitrate_bps: float
    frame_bytes: int
    frames_per_packet: int
    modulation: str

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "bitrate_bps": _POSITIVE,
                "frame_bytes": Integer(at_least=1),
                "frames_per_packet": Integer(at_least=1),
            },
        )


# WHOI Micro-Modem packet rates. Frame sizes, frames per packet and coding: pyAcomms
# (whoi-acomms, acomms/messageparams.py, ``Rates``) and Goby's MMDriver
# (``PACKET_FRAME_COUNT = {1, 3, 3, 2, 2, 8}``). Bit rates: rate 0 is 80 bit/s FH-FSK and rate 5
# "~5000 bps" burst rate (acomms.whoi.edu/micro-modem: "Data Rates: 80-5400 bps", "A Rate 5 PSK
# packet has a Burst Rate of ~5000bps"). Rates 1-4 are the commonly cited nominal values (~500,
# ~500, ~1300, ~1300 bit/s): every Micro-Modem PSK packet lasts about 3 s (the same table gives
# 2.95 s for rate 6), and 3x64 B / 3 s ~ 500 bit/s, 2x256 B / 3 s ~ 1300 bit/s. Rate 6 is rate 2's
# coding (DSS 1/15) in six 32-byte frames (pyAcomms: "DSS 1/15 (32B frames)"): the same 1536 bits
# a packet, so the same ~500 bit/s. Not checked against WHOI's full table, which we could not
# read whole. The Micro-Modem driver's table (d2caf_adapters.modems.micromodem.RATES) has the
# same frames; tests/unit/test_micromodem_driver.py holds the two together.
MICROMODEM_RATES: dict[int, ModemRate] = {
    0: ModemRate(0, 80.0, 32, 1, "FH-FSK"),
    1: ModemRate(1, 500.0, 64, 3, "PSK, BCH 128:8"),
    2: ModemRate(2, 500.0, 64, 3, "PSK, DSS 1/15"),
    3: ModemRate(3, 1300.0, 256, 2, "PSK, DSS 1/7"),
    4: ModemRate(4, 1300.0, 256, 2, "PSK, BCH 64:10"),
    5: ModemRate(5, 5000.0, 256, 8, "PSK, Hamming 14:9"),
    6: ModemRate(6, 500.0, 32, 6, "PSK, DSS 1/15 (32-byte frames)"),
}


# --------------------------------------------------------------------------- loss models


@dataclass(frozen=True)
class RangeLoss:
    """Probability of losing a frame as a function of range: a logistic curve.

    ``p(r) = base_loss + (1 - base_loss) / (1 + exp(-(r - range_50_m) / width_m))``

    ``base_loss`` is the floor at short range (multipath, noise); the range term is 50 % at
    ``range_50_m`` and goes from 12 % to 88 % over ``range_50_m ± 2 * width_m``. At 0 m it adds
    ``1 / (1 + exp(range_50_m / width_m))`` (0.05 % with the defaults).
    """

    base_loss: float = 0.02
    range_50_m: float = 3000.0
    width_m: float = 400.0

    def __post_init__(self) -> None:
        check_fields(
            self,
            {
                "base_loss": Real(at_least=0.0, below=1.0),
                "range_50_m": _POSITIVE,
                "width_m": _POSITIVE,
            },
        )

    def probability(self, range_m: float) -> float:
        """The loss probability at ``range_m`` metres."""
        x = (range_m - self.range_50_m) / self.width_m
        # exp overflows beyond ~709; the curve is 0 or 1 to double precision long before.
        logistic = 1.0 if x > 700 else (0.0 if x < -700 else 1.0 / (1.0 + math.exp(-x)))
        return self.base_loss + (1.0 - self.base_loss) * logistic


@dataclass(frozen=True)
class GilbertElliott:
    """Bursty loss: a two-state (good/bad) Markov chain per directed link, one step per frame.

    Each frame is lost with ``loss_good`` or ``loss_bad`` according to the link's current state,
    then the state moves (good -> bad with ``p_good_to_bad``, bad -> good with
    ``p_bad_to_good``). Each link starts in a state drawn from the stationary distribution, so
    the long-run loss rate is :attr:`stationary_loss` from the first frame on. Mean burst
    length (frames in the bad state) is ``1 / p_bad_to_good``.
    """

    p_good_to_bad: float = 0.02
    p_bad_to_good: float = 0.25
    loss_good: float = 0.0
    loss_bad: float = 0.8

    def __post_init__(self) -> None:
        transition = Real(above=0.0, at_most=1.0)
        check_fields(
            self,
            {
                "p_good_to_bad": transition,
                "p_bad_to_good": transition,
                "loss_good": _PROBABILITY,
                "loss_bad": _PROBABILITY,
            },
        )

    @property
    def stationary_bad(self) -> float:
        """The long-run fraction of frames sent in the bad state."""
        return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)

    @property
    def stationary_loss(self) -> float:
        """The long-run loss rate of this chain alone."""
        bad = self.stationary_bad
        return (1.0 - bad) * self.loss_good + bad * self.loss_bad


# --------------------------------------------------------------------------- schedule, blackouts


@dataclass(frozen=True)
class TdmaSchedule:
    """Time-division access: slot ``k`` of every cycle belongs to node ``order[k]``.

    Cycles start at t = 0 and last ``slot_s * len(order)``. A node may start a frame at ``t``
    only if ``slot_start <= t < slot_start + slot_s - guard_s`` for one of its slots: the last
    ``guard_s`` of a slot is kept quiet so that a frame started late still arrives before the
    next slot (choose ``guard_s >= air time + max range / sound speed`` for no overlap between
    slots). A node may appear more than once in ``order`` (a gateway with two slots).
    """

    slot_s: float
    order: tuple[int, ...]
    guard_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "order", tuple(self.order))
        check_fields(
            self,
            {"slot_s": _POSITIVE, "order": ListOf(_NODE, min_items=1), "guard_s": _NOT_NEGATIVE},
        )
        _require(
            self.guard_s < self.slot_s, "guard_s", f"less than slot_s ({self.slot_s})", self.guard_s
        )

    @property
    def cycle_s(self) -> float:
        """The length of one full round of slots."""
        return self.slot_s * len(self.order)

    def _slots_of(self, node: int) -> tuple[int, ...]:
        slots = _slot_indices(self.order, node)
        if not slots:
            raise TransportError(f"tdma: node {node} has no slot in order {self.order}")
        return slots

    def _starts_near(self, node: int, t: float) -> list[float]:
        # The same expression everywhere, so a start returned by next_slot_start is in its slot;
        # neighbouring cycles absorb rounding in floor().
        cycle = math.floor(t / self.cycle_s)
        return [
            c * self.cycle_s + k * self.slot_s
            for c in (cycle - 1, cycle, cycle + 1, cycle + 2)
            for k in self._slots_of(node)
        ]

    def may_start(self, node: int, now_s: float) -> bool:
        """Whether ``node`` may start a frame at ``now_s``."""
        window_s = self.slot_s - self.guard_s
        return any(s <= now_s < s + window_s for s in self._starts_near(node, now_s))

    def next_slot_start(self, node: int, now_s: float) -> float:
        """The start of the first slot of ``node`` at or after ``now_s``."""
        return min(s for s in self._starts_near(node, now_s) if s >= now_s)

    def longest_gap_s(self, node: int) -> float:
        """The longest time between the starts of two slots of ``node`` in a row: at worst,
        how long its news waits for the channel (the cycle, for a node with one slot)."""
        slots = self._slots_of(node)
        later = (*slots[1:], slots[0] + len(self.order))
        return max(b - a for a, b in zip(slots, later, strict=True)) * self.slot_s


@functools.lru_cache(maxsize=4096)
def _slot_indices(order: tuple[int, ...], node: int) -> tuple[int, ...]:
    # asked at every send and every wake-up of every node: worked out once per schedule
    return tuple(k for k, owner in enumerate(order) if owner == node)


@dataclass(frozen=True)
class Blackout:
    """A period when the listed nodes (``None``: every node) neither send nor hear anything."""

    start_s: float
    end_s: float
    nodes: frozenset[int] | None = None

    def __post_init__(self) -> None:
        check_fields(self, {"start_s": Real(), "end_s": Real()})
        _require(
            self.end_s > self.start_s, "end_s", f"a time after start_s ({self.start_s})", self.end_s
        )
        if self.nodes is not None:
            object.__setattr__(self, "nodes", frozenset(self.nodes))
            ListOf(_NODE, min_items=1).validate(list(self.nodes), "nodes", error=ConfigError)

    def affects(self, node: int) -> bool:
        return self.nodes is None or node in self.nodes

    def overlaps(self, start_s: float, end_s: float) -> bool:
        """Whether the blackout overlaps the open interval ``(start_s, end_s)``."""
        return start_s < self.end_s and self.start_s < end_s


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ChannelConfig:
    """Parameters of an :class:`AcousticChannel` (validated on construction).

    ``rate`` is a Micro-Modem rate number (0-5) or a :class:`ModemRate` of another modem.
    ``acquisition_s`` is added to every frame's air time. ``pad_to_frame`` makes every frame
    last as long as a full frame of the rate, as the modem sends it.
    """

    rate: int | ModemRate = 0
    sound_speed_mps: float = 1500.0
    loss: RangeLoss = field(default_factory=RangeLoss)
    burst: GilbertElliott | None = None
    tdma: TdmaSchedule | None = None
    blackouts: tuple[Blackout, ...] = ()
    max_range_m: float = 6000.0
    acquisition_s: float = 0.0
    pad_to_frame: bool = True
    strict_tdma: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "blackouts", tuple(self.blackouts))
        kinds: dict[str, Kind[Any]] = {
            "sound_speed_mps": _POSITIVE,
            "max_range_m": _POSITIVE,
            "acquisition_s": _NOT_NEGATIVE,
            "pad_to_frame": Boolean(),
            "strict_tdma": Boolean(),
        }
        if not isinstance(self.rate, ModemRate):
            kinds["rate"] = Integer(at_least=min(MICROMODEM_RATES), at_most=max(MICROMODEM_RATES))
        check_fields(self, kinds)
        _require(isinstance(self.loss, RangeLoss), "loss", "a RangeLoss", self.loss)
        _require(
            self.burst is None or isinstance(self.burst, GilbertElliott),
            "burst",
            "a GilbertElliott or None",
            self.burst,
        )
        _require(
            self.tdma is None or isinstance(self.tdma, TdmaSchedule),
            "tdma",
            "a TdmaSchedule or None",
            self.tdma,
        )
        for index, blackout in enumerate(self.blackouts):
            _require(isinstance(blackout, Blackout), f"blackouts[{index}]", "a Blackout", blackout)

    @property
    def modem(self) -> ModemRate:
        """The modem rate in use."""
        return self.rate if isinstance(self.rate, ModemRate) else MICROMODEM_RATES[self.rate]
