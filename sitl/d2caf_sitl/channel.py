"""The acoustic channel model: who hears a frame, when, and why not (sans-I/O, seeded).

One :class:`AcousticChannel` serves both the in-process simulator (as the
:class:`d2caf.transport.Medium` of a :class:`~d2caf.transport.MediumHub`) and the multi-process
channel broker (:mod:`d2caf_sitl.broker`). It never reads a clock and does no I/O: every method
takes ``now_s``, time must not go backwards, and all randomness comes from ``random.Random``
streams derived from the seed, so a seed and a call sequence give the same deliveries.

The model, per transmission of one frame by node ``s`` at ``sent_s``:

* **Broadcast.** Every other node with a position may receive it. Positions are taken at
  transmit time: vehicles move < 3 m/s while sound crosses a kilometre in 0.67 s, so the error
  is a few milliseconds.
* **Timing.** The reception at node ``d`` spans ``[sent_s + range_m / sound_speed_mps,
  arrival_s]`` with ``arrival_s = sent_s + range_m / sound_speed_mps + air_time_s``; the
  delivery is final (returned by :meth:`AcousticChannel.poll`) once ``now_s >= arrival_s``.
* **Air time** = ``acquisition_s + 8 * frame_bytes / bitrate_bps`` (the modem sends whole
  frames; ``pad_to_frame=False`` counts only the bytes given). The Micro-Modem rates are burst
  rates with probe and preamble folded in, so ``acquisition_s`` defaults to 0 and rate 0 gives
  ``8 * 32 / 80 = 3.2 s``.
* **Loss.** Beyond ``max_range_m`` nothing arrives (``out_of_range``). Otherwise the frame is
  lost at random with probability ``1 - (1 - p_range) * (1 - p_burst)``: :class:`RangeLoss`
  (a logistic in range) and, optionally, a two-state :class:`GilbertElliott` chain per directed
  link, advanced once per frame on that link.
* **Half-duplex.** A node does not hear while it transmits: a reception that overlaps any of the
  receiver's own transmissions is lost (``half_duplex``).
* **Collisions.** Two receptions that overlap in time at the same receiver are both lost
  (``collision``). Every frame within ``max_range_m`` occupies the receiver, whether or not it
  would have been decoded.
* **Blackouts.** A frame to or from a node in a :class:`Blackout` is lost (``blackout``) if the
  blackout overlaps any part of ``[sent_s, arrival_s]``, from the first bit sent to the last
  bit received.
* **TDMA.** With a :class:`TdmaSchedule`, a node may start a frame only inside one of its
  slots; :meth:`AcousticChannel.transmit` refuses other times unless ``strict_tdma=False``.

A lost frame is counted under one cause, the first that applies in the order ``out_of_range``,
``blackout``, ``half_duplex``, ``collision``, ``range``, ``burst`` (the fixed physical causes
first, then the random ones). Overlap means overlap of open intervals: a reception that ends
exactly when another starts does not collide with it.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from d2caf.errors import TransportError
from d2caf.numbers import is_finite
from d2caf.transport import Delivery
from d2caf_sitl.channel_config import (
    MICROMODEM_RATES,
    Blackout,
    ChannelConfig,
    GilbertElliott,
    ModemRate,
    RangeLoss,
    TdmaSchedule,
)
from d2caf_sitl.channel_document import channel_config_from_mapping

__all__ = [
    "LOSS_CAUSES",
    "MICROMODEM_RATES",
    "AcousticChannel",
    "Blackout",
    "ChannelConfig",
    "ChannelLinkStats",
    "ChannelStats",
    "Delivery",
    "GilbertElliott",
    "LossCause",
    "ModemRate",
    "RangeLoss",
    "TdmaSchedule",
    "channel_config_from_mapping",
]

LossCause = Literal["out_of_range", "blackout", "half_duplex", "collision", "range", "burst"]
LOSS_CAUSES: tuple[LossCause, ...] = (
    "out_of_range",
    "blackout",
    "half_duplex",
    "collision",
    "range",
    "burst",
)
"""Every cause of loss, in the order of precedence used to attribute a lost frame."""


def _finite(value: object) -> bool:
    return not isinstance(value, bool) and is_finite(value)


# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class ChannelLinkStats:
    """Frames on one directed link (or all links): ``sent == delivered + lost_total + pending``.

    ``sent`` counts every frame the source sent while the destination had a position;
    ``pending`` those still in the water; ``lost`` has every cause of :data:`LOSS_CAUSES`.
    """

    sent: int
    delivered: int
    pending: int
    lost: Mapping[LossCause, int]

    @property
    def lost_total(self) -> int:
        return sum(self.lost.values())


@dataclass(frozen=True)
class ChannelStats:
    """Per directed link ``(source, destination)`` and in total; ``transmissions`` accepted."""

    transmissions: int
    links: Mapping[tuple[int, int], ChannelLinkStats]
    total: ChannelLinkStats


class _Counter:
    __slots__ = ("delivered", "lost", "pending", "sent")

    def __init__(self) -> None:
        self.sent = 0
        self.delivered = 0
        self.pending = 0
        self.lost: dict[LossCause, int] = dict.fromkeys(LOSS_CAUSES, 0)

    def freeze(self) -> ChannelLinkStats:
        return ChannelLinkStats(self.sent, self.delivered, self.pending, dict(self.lost))


# --------------------------------------------------------------------------- the channel


class _Reception:
    """One frame on its way to one receiver; flags collect what went wrong."""

    __slots__ = (
        "arrival_s",
        "blackout",
        "collided",
        "data",
        "deaf",
        "destination",
        "random_cause",
        "sent_s",
        "source",
        "start_s",
        "tx_id",
    )

    def __init__(
        self,
        tx_id: int,
        source: int,
        destination: int,
        data: bytes,
        sent_s: float,
        start_s: float,
        arrival_s: float,
    ) -> None:
        self.tx_id = tx_id
        self.source = source
        self.destination = destination
        self.data = data
        self.sent_s = sent_s
        self.start_s = start_s
        self.arrival_s = arrival_s
        self.random_cause: LossCause | None = None
        self.blackout = False
        self.collided = False
        self.deaf = False  # the receiver was transmitting (half-duplex)

    def cause(self) -> LossCause | None:
        if self.blackout:
            return "blackout"
        if self.deaf:
            return "half_duplex"
        if self.collided:
            return "collision"
        return self.random_cause


class _Link:
    """The random state of one directed link: its own stream, so links do not perturb each other."""

    __slots__ = ("bad", "rng")

    def __init__(self, seed: int, source: int, destination: int) -> None:
        # A str seed is hashed with SHA-512 by random.Random: stable across runs and platforms.
        self.rng = random.Random(f"d2caf-channel:{seed}:{source}->{destination}")
        self.bad: bool | None = None  # Gilbert-Elliott state, drawn on first use


def _overlap(a_start: float, a_end: float, b_start: float, b_end: float) -> bool:
    return a_start < b_end and b_start < a_end


class AcousticChannel:
    """The shared acoustic medium of a squad (see the module docstring for the model).

    Nodes are integers with positions (:meth:`set_position`). :meth:`transmit` puts a frame in
    the water, :meth:`poll` returns the deliveries that are final, :meth:`next_event_s` says
    when the next one will be. Calls must not go back in time.
    """

    def __init__(self, config: ChannelConfig | None = None, seed: int = 0) -> None:
        self.config = config if config is not None else ChannelConfig()
        self.seed = seed
        self._positions: dict[int, tuple[float, float, float]] = {}
        self._links: dict[tuple[int, int], _Link] = {}
        self._counters: dict[tuple[int, int], _Counter] = {}
        self._pending: list[tuple[float, int, int, _Reception]] = []  # heap by arrival
        self._in_air: dict[int, list[_Reception]] = {}  # by receiver, not yet ended
        self._own_tx: dict[int, list[tuple[float, float]]] = {}  # by sender, not yet ended
        self._prune_s = math.inf
        """The earliest end among the first of each node's lists: _advance has nothing to
        prune before it (every step asks the channel of every node: no loop over all nodes)."""
        self._next_tx_id = 0
        self._now_s = -math.inf

    # ----------------------------------------------------------------- geometry and timing

    @property
    def modem(self) -> ModemRate:
        return self.config.modem

    def set_position(self, node: int, east_m: float, north_m: float, depth_m: float = 0.0) -> None:
        """Place ``node`` (metres east, north, and down from the surface)."""
        for name, value in (("east_m", east_m), ("north_m", north_m), ("depth_m", depth_m)):
            if not _finite(value):
                raise TransportError(f"node {node}: {name} must be a finite number, got {value!r}")
        self._positions[node] = (float(east_m), float(north_m), float(depth_m))

    def position(self, node: int) -> tuple[float, float, float] | None:
        """``(east_m, north_m, depth_m)`` of ``node``, or ``None`` if it has none."""
        return self._positions.get(node)

    def range_m(self, a: int, b: int) -> float:
        """Straight-line distance between two placed nodes."""
        return math.dist(self._placed(a), self._placed(b))

    def air_time_s(self, nbytes: int) -> float:
        """How long a frame of ``nbytes`` occupies the water at the configured rate."""
        modem = self.modem
        if nbytes < 1 or nbytes > modem.frame_bytes:
            raise TransportError(
                f"a frame of {nbytes} bytes does not fit rate {modem.rate}"
                f" (1 to {modem.frame_bytes} bytes)"
            )
        sent_bytes = modem.frame_bytes if self.config.pad_to_frame else nbytes
        return self.config.acquisition_s + 8 * sent_bytes / modem.bitrate_bps

    def in_blackout(self, node: int, now_s: float) -> bool:
        """Whether a blackout affecting ``node`` covers ``now_s``."""
        return any(b.affects(node) and b.start_s <= now_s < b.end_s for b in self.config.blackouts)

    def next_transmit_s(self, node: int, now_s: float) -> float:
        """The earliest time at or after ``now_s`` at which ``node`` may start a frame.

        It waits for the node's own frame in progress to end and, with TDMA, for its slot.
        """
        start = max(now_s, self._busy_until(node))
        tdma = self.config.tdma
        if tdma is None or tdma.may_start(node, start):
            return start
        return tdma.next_slot_start(node, start)

    # ----------------------------------------------------------------- transmit and poll

    def transmit(self, node: int, data: bytes, now_s: float) -> int:
        """Start sending ``data`` (one frame) from ``node`` at ``now_s``; returns its id.

        Raises :class:`TransportError` for a frame larger than the rate's frame size, an empty
        frame, a node without a position, a node still sending its previous frame, and (with
        ``strict_tdma``) a start outside the node's TDMA slot.
        """
        self._advance(now_s)
        air_s = self.air_time_s(len(data))  # refuses empty and oversized frames
        origin = self._placed(node)
        if self._busy_until(node) > now_s:
            raise TransportError(
                f"node {node} is still transmitting until t={self._busy_until(node):.3f} s"
            )
        tdma = self.config.tdma
        if tdma is not None and self.config.strict_tdma and not tdma.may_start(node, now_s):
            raise TransportError(
                f"node {node} may not transmit at t={now_s:.3f} s: outside its TDMA slot"
                f" (next slot at t={tdma.next_slot_start(node, now_s):.3f} s)"
            )
        tx_id = self._next_tx_id
        self._next_tx_id += 1
        payload = bytes(data)
        end_s = now_s + air_s
        # Half-duplex: what is already on its way to this node and overlaps this frame is lost.
        for reception in self._in_air.get(node, ()):
            if _overlap(now_s, end_s, reception.start_s, reception.arrival_s):
                reception.deaf = True
        own = self._own_tx.setdefault(node, [])
        own.append((now_s, end_s))
        self._prune_s = min(self._prune_s, own[0][1])
        for destination in sorted(self._positions):
            if destination != node:
                self._launch(tx_id, node, destination, origin, payload, now_s, air_s)
        return tx_id

    def poll(self, now_s: float) -> list[Delivery]:
        """Deliveries that are final by ``now_s`` (``arrival_s <= now_s``), in arrival order.

        Each reception is reported once; lost ones only update :meth:`stats`.
        """
        self._advance(now_s)
        ready: list[Delivery] = []
        while self._pending and self._pending[0][0] <= now_s:
            _, _, _, reception = heapq.heappop(self._pending)
            counter = self._counters[(reception.source, reception.destination)]
            counter.pending -= 1
            cause = reception.cause()
            if cause is None:
                counter.delivered += 1
                ready.append(
                    Delivery(
                        reception.source,
                        reception.destination,
                        reception.data,
                        reception.sent_s,
                        reception.arrival_s,
                    )
                )
            else:
                counter.lost[cause] += 1
        return ready

    def next_event_s(self) -> float | None:
        """When the next pending reception becomes final (delivered or lost), or ``None``."""
        return self._pending[0][0] if self._pending else None

    def stats(self) -> ChannelStats:
        """Frames sent, delivered, pending and lost by cause, per directed link and in total."""
        total = _Counter()
        links: dict[tuple[int, int], ChannelLinkStats] = {}
        for key in sorted(self._counters):
            counter = self._counters[key]
            links[key] = counter.freeze()
            total.sent += counter.sent
            total.delivered += counter.delivered
            total.pending += counter.pending
            for cause in LOSS_CAUSES:
                total.lost[cause] += counter.lost[cause]
        return ChannelStats(self._next_tx_id, links, total.freeze())

    # ----------------------------------------------------------------- internals

    def _placed(self, node: int) -> tuple[float, float, float]:
        position = self._positions.get(node)
        if position is None:
            raise TransportError(f"node {node} has no position: call set_position first")
        return position

    def _busy_until(self, node: int) -> float:
        own = self._own_tx.get(node)
        return own[-1][1] if own else -math.inf

    def _advance(self, now_s: float) -> None:
        if not _finite(now_s):
            raise TransportError(f"now_s must be a finite time, got {now_s!r}")
        if now_s < self._now_s:
            raise TransportError(f"time went backwards: {now_s} s after {self._now_s} s")
        self._now_s = now_s
        if now_s < self._prune_s:
            return
        # Anything that ended by now cannot overlap a frame sent from now on.
        for receptions in self._in_air.values():
            if receptions and receptions[0].arrival_s <= now_s:
                receptions[:] = [r for r in receptions if r.arrival_s > now_s]
        for own in self._own_tx.values():
            if own and own[0][1] <= now_s:
                own[:] = [interval for interval in own if interval[1] > now_s]
        firsts = [r[0].arrival_s for r in self._in_air.values() if r]
        firsts += [own[0][1] for own in self._own_tx.values() if own]
        self._prune_s = min(firsts, default=math.inf)

    def _link(self, source: int, destination: int) -> _Link:
        key = (source, destination)
        link = self._links.get(key)
        if link is None:
            link = self._links[key] = _Link(self.seed, source, destination)
            self._counters[key] = _Counter()
        return link

    def _launch(
        self,
        tx_id: int,
        source: int,
        destination: int,
        origin: tuple[float, float, float],
        data: bytes,
        sent_s: float,
        air_s: float,
    ) -> None:
        link = self._link(source, destination)
        counter = self._counters[(source, destination)]
        counter.sent += 1
        range_m = math.dist(origin, self._positions[destination])
        if range_m > self.config.max_range_m:
            counter.lost["out_of_range"] += 1
            return
        start_s = sent_s + range_m / self.config.sound_speed_mps
        arrival_s = start_s + air_s
        reception = _Reception(tx_id, source, destination, data, sent_s, start_s, arrival_s)
        reception.random_cause = self._draw_loss(link, range_m)
        reception.blackout = any(
            (b.affects(source) or b.affects(destination)) and b.overlaps(sent_s, arrival_s)
            for b in self.config.blackouts
        )
        for own_start, own_end in self._own_tx.get(destination, ()):
            if _overlap(own_start, own_end, start_s, arrival_s):
                reception.deaf = True
        in_air = self._in_air.setdefault(destination, [])
        for other in in_air:
            if _overlap(other.start_s, other.arrival_s, start_s, arrival_s):
                other.collided = True
                reception.collided = True
        in_air.append(reception)
        in_air.sort(key=lambda r: r.arrival_s)  # pruning in _advance looks at the first
        self._prune_s = min(self._prune_s, in_air[0].arrival_s)
        counter.pending += 1
        heapq.heappush(self._pending, (arrival_s, tx_id, destination, reception))

    def _draw_loss(self, link: _Link, range_m: float) -> LossCause | None:
        # Always the same draws per frame, so one link's stream never depends on outcomes.
        rng = link.rng
        lost_to_range = rng.random() < self.config.loss.probability(range_m)
        burst = self.config.burst
        lost_to_burst = False
        if burst is not None:
            if link.bad is None:
                link.bad = rng.random() < burst.stationary_bad
            lost_to_burst = rng.random() < (burst.loss_bad if link.bad else burst.loss_good)
            flip = rng.random() < (burst.p_bad_to_good if link.bad else burst.p_good_to_bad)
            link.bad = link.bad != flip
        if lost_to_range:
            return "range"
        return "burst" if lost_to_burst else None
