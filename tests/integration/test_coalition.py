"""Coalition forming on the acoustic channel model: squads of 2-12 join, lose a member, agree.

Every member is a real instance stack, in process and on a virtual clock: a CommunicationsManager
with one acoustic stream (FrameCodec over MediumHub(AcousticChannel), outgoing queues) carrying
``d2caf.Status`` and ``d2caf.Sync``, a :class:`Coalition` and a :class:`CollaboratorManager`.

The link is a Micro-Modem at rate 0 (32-byte frames, 3.2 s of air time) with 10 s TDMA slots,
one per member (guard 6.5 s: air time plus 4.2 km of travel). In its slot a member sends one
frame: its Status (the heartbeat that keeps it a member) and, while synchronising, its latest
Sync. The members lie in a 3 km square; the range loss is moved out to 6 km so that the frame
loss is ``base_loss`` (0, 25 or 50 %) plus at most ~1 %.

The deployment sizes its timeouts to the link, as an operator would:

* ``member_timeout_s``: enough cycles that a live member is missed for a whole timeout with
  probability < 1e-6 (3 cycles on a clean link, 11 at 25 % loss, 22 at 50 %);
* ``consensus_window_s``: enough cycles that a member's disagreement is heard in a window with
  probability > 95 % (2, 3 and 5 cycles);
* ``max_sync_s`` = member timeout + 3 windows; Syncs every cycle.

Each run: members start at random times over two cycles (joining), the squad converges, then
one member goes silent (leaving) and the rest converge again. Convergence time is from the
last join (or the silence) to the moment from which every active member is steady and believes
the true size. The runs also check the protocol's promise: once every belief agrees, no member
stays synchronising longer than ``consensus_window_s`` plus two slots (the frames in flight),
and no synchronisation outlasts ``max_sync_s``.
"""

from __future__ import annotations

import math
import random
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import hypothesis
import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.coalition import MAX_SQUAD_SIZE, Coalition, CoalitionState, CoalitionTransition
from d2caf.codec import CodecRegistry
from d2caf.collaborators import CollaboratorManager, Liveness
from d2caf.comms import CommunicationsManager, DataStream
from d2caf.errors import ConfigError, UsageError
from d2caf.link.frames import FrameCodec, FrameConfig
from d2caf.link.queue import OutgoingQueues, QueuePolicy
from d2caf.transport import MediumHub
from d2caf_codecs.sets import d2caf_message_set
from d2caf_sitl.channel import AcousticChannel, ChannelConfig, RangeLoss, TdmaSchedule

KEY = bytes(range(16))
SLOT_S = 10.0
GUARD_S = 6.5  # 3.2 s of air time + 4.24 km (the square's diagonal) at 1500 m/s
AREA_M = 3000.0
SEND_DELAY_S = 0.01  # a member sends just after it has digested what arrived by its slot
SEEDS = 16
LOSSES = (0.0, 0.25, 0.5)
SIZES = (2, 3, 5, 8, 12)


@dataclass(frozen=True)
class Settings:
    """One deployment: squad size, link loss and the timeouts sized to them."""

    size: int
    base_loss: float
    max_range_m: float = 6000.0

    @property
    def cycle_s(self) -> float:
        return self.size * SLOT_S

    @property
    def effective_loss(self) -> float:
        return self.base_loss + 0.02  # what the operator plans for: base plus a margin

    @property
    def member_timeout_s(self) -> float:
        cycles = max(3, math.ceil(math.log(1e-6) / math.log(self.effective_loss)))
        return cycles * self.cycle_s

    @property
    def consensus_window_s(self) -> float:
        cycles = max(2, math.ceil(math.log(0.05) / math.log(self.effective_loss)))
        return cycles * self.cycle_s

    @property
    def max_sync_s(self) -> float:
        return self.member_timeout_s + 3 * self.consensus_window_s

    @property
    def agreement_bound_s(self) -> float:
        """How long a member may stay synchronising once every belief agrees."""
        return self.consensus_window_s + 2 * SLOT_S

    def coalition(self, node: int, capability_bits: int) -> Coalition:
        return Coalition(
            node,
            capability_bits,
            sync_period_s=self.cycle_s,
            consensus_window_s=self.consensus_window_s,
            member_timeout_s=self.member_timeout_s,
            max_sync_s=self.max_sync_s,
        )

    def channel_config(self, order: tuple[int, ...]) -> ChannelConfig:
        return ChannelConfig(
            rate=0,
            loss=RangeLoss(base_loss=self.base_loss, range_50_m=6000.0, width_m=400.0),
            tdma=TdmaSchedule(slot_s=SLOT_S, order=order, guard_s=GUARD_S),
            max_range_m=self.max_range_m,
        )


class Member:
    """One instance: comms over the acoustic hub, the coalition, the collaborator manager."""

    def __init__(self, node: int, hub: MediumHub, settings: Settings, capability_bits: int):
        self.node = node
        self.capability_bits = capability_bits
        self.position = (0.0, 0.0, 0.0)
        self.active = False
        self.deaf = False  # a broken receiver: it hears nothing
        self.now_s = 0.0
        self.coalition = settings.coalition(node, capability_bits)
        self.collaborators = CollaboratorManager(
            node,
            stale_after_s=settings.member_timeout_s / 2,
            lost_after_s=settings.member_timeout_s,
        )
        self.registry = CodecRegistry()
        self.comms = CommunicationsManager(self.registry, node)
        policies = {
            "d2caf.Sync": QueuePolicy(priority=4.0, ttl_s=settings.cycle_s, max_queued=1),
            "d2caf.Status": QueuePolicy(priority=1.0, ttl_s=settings.cycle_s, max_queued=1),
        }
        self.comms.add_stream(
            DataStream(
                "acoustic",
                hub.transport(node),
                FrameCodec(d2caf_message_set(), FrameConfig(auth_key=KEY), local_id=node),
                OutgoingQueues(policies),
                ack_frames=False,  # nothing is acked: keep the frame for Status and Sync
            )
        )
        self.pending_sync: dict[str, Any] | None = None
        self.transitions: list[CoalitionTransition] = []

    def _digest(self, received: list[tuple[str, int, str, dict[str, Any]]]) -> None:
        if self.deaf:
            return
        for _stream, source, key, message in received:
            self.collaborators.heard(source, key, message, self.now_s)
            self.coalition.on_heard(source, self.now_s)
            if key == "d2caf.Sync":
                self.coalition.on_sync(message, self.now_s)

    def status(self, now_s: float) -> dict[str, Any]:
        east_m, north_m, depth_m = self.position
        return {
            "sender": self.node,
            "time_of_day_s": now_s % 86396,
            "east_m": east_m,
            "north_m": north_m,
            "depth_m": depth_m,
            "heading_deg": 0.0,
            "speed_mps": 1.5,
            "energy_pct": 80,
            "current_task": None,
            "capability_bits": self.capability_bits,
            "squad_size": self.coalition.squad_size,
        }

    def listen(self, now_s: float) -> None:
        """Take what arrived, then let the coalition act (its Sync waits for our slot)."""
        self.now_s = now_s
        self._digest(self.comms.step(now_s).received)
        self.collaborators.step(now_s)
        syncs = self.coalition.step(now_s)
        if syncs:
            self.pending_sync = syncs[-1]
        self.transitions += self.coalition.take_transitions()

    def speak(self, now_s: float) -> None:
        """Our slot: one frame with the Status and, while synchronising, the latest Sync."""
        self.now_s = now_s
        if self.pending_sync is not None and self.coalition.suspended:
            self.comms.send("d2caf.Sync", self.pending_sync, now_s=now_s)
        self.pending_sync = None
        self.comms.send("d2caf.Status", self.status(now_s), now_s=now_s)
        report = self.comms.step(now_s)
        assert report.sent, f"member {self.node} could not send in its slot: {report}"
        self._digest(report.received)


@dataclass
class Outcome:
    """What one run measured."""

    join_s: float
    leave_s: float
    max_excess_s: float  # longest stay in synchronisation after every belief agreed
    longest_sync_s: float
    timeouts: int
    episodes: int
    frames_sent: int
    frames_lost: int


@dataclass
class Squad:
    """The members on one channel, ticked slot by slot."""

    settings: Settings
    seed: int
    positions: list[tuple[float, float, float]] | None = None
    members: list[Member] = field(init=False)
    channel: AcousticChannel = field(init=False)
    tick_index: int = field(init=False, default=0)
    agree_since_s: float | None = field(init=False, default=None)
    max_excess_s: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        rng = random.Random(f"squad:{self.seed}")
        order = tuple(range(self.settings.size))
        self.channel = AcousticChannel(self.settings.channel_config(order), seed=self.seed)
        hub = MediumHub(self.channel)
        self.members = [Member(node, hub, self.settings, rng.randrange(1, 16)) for node in order]
        for index, member in enumerate(self.members):
            if self.positions is not None:
                member.position = self.positions[index]
            else:
                member.position = (
                    rng.uniform(0, AREA_M),
                    rng.uniform(0, AREA_M),
                    rng.uniform(0, 50),
                )

    @property
    def now_s(self) -> float:
        return self.tick_index * SLOT_S

    def active(self) -> list[Member]:
        return [member for member in self.members if member.active]

    def start(self, member: Member) -> None:
        self.channel.set_position(member.node, *member.position)
        member.active = True

    def agreed(self) -> bool:
        active = self.active()
        return all(m.coalition.squad_size == len(active) for m in active)

    def converged(self) -> bool:
        return self.agreed() and not any(m.coalition.suspended for m in self.active())

    def tick(self) -> None:
        now_s = self.now_s
        for member in self.active():
            member.listen(now_s)
        self._observe(now_s)
        owner = self.members[self.tick_index % self.settings.size]
        if owner.active:
            owner.speak(now_s + SEND_DELAY_S)
        self.tick_index += 1

    def _observe(self, now_s: float) -> None:
        if not self.agreed():
            self.agree_since_s = None
            return
        if self.agree_since_s is None:
            self.agree_since_s = now_s
        for member in self.active():
            if member.coalition.suspended:
                self.max_excess_s = max(self.max_excess_s, now_s - self.agree_since_s)

    def run_until_converged(self, since_s: float, limit_s: float, hold_s: float) -> float:
        """Tick until converged for ``hold_s``; the convergence time counted from ``since_s``."""
        converged_at: float | None = None
        while True:
            self.tick()
            now_s = self.now_s - SLOT_S  # the tick just done
            if self.converged():
                converged_at = now_s if converged_at is None else converged_at
                if now_s - converged_at >= hold_s:
                    return converged_at - since_s
            else:
                converged_at = None
            if now_s - since_s > limit_s:
                raise AssertionError(self.describe(f"no consensus {limit_s:.0f} s after"))

    def describe(self, what: str) -> str:
        lines = [f"{what} t={self.now_s:.0f} s ({self.settings}, seed {self.seed}):"]
        for m in self.members:
            lines.append(
                f"  {m.node}: active={m.active} {m.coalition.state} size={m.coalition.squad_size}"
                f" members={sorted(m.coalition.members())}"
            )
        return "\n".join(lines)


def run_join_and_leave(settings: Settings, seed: int) -> Outcome:
    squad = Squad(settings, seed)
    rng = random.Random(f"joins:{seed}")
    cycle = settings.cycle_s
    starts = {0: 0} | {m.node: rng.randrange(0, int(2 * cycle / SLOT_S)) for m in squad.members[1:]}
    limit_s = settings.max_sync_s + settings.member_timeout_s + 2 * settings.consensus_window_s
    hold_s = 2 * cycle
    # joining: members come up at their start ticks
    last_join_tick = max(starts.values())
    while squad.tick_index <= last_join_tick:
        for member in squad.members:
            if starts[member.node] == squad.tick_index:
                squad.start(member)
        squad.tick()
    join_s = squad.run_until_converged(last_join_tick * SLOT_S, limit_s, hold_s)
    for member in squad.members:
        others = {m.node for m in squad.members} - {member.node}
        known = {c.id for c in member.collaborators.members(squad.now_s)}
        assert known == others, squad.describe(f"member {member.node} knows {known}")
        for other in squad.members:
            if other is not member:
                heard = member.collaborators.get(other.node)
                assert heard is not None and heard.capability_bits == other.capability_bits
    # leaving: one member falls silent
    leaver = squad.members[rng.randrange(settings.size)]
    leaver.active = False
    left_at_s = squad.now_s
    leave_s = squad.run_until_converged(left_at_s, limit_s, hold_s)
    for member in squad.active():
        assert member.collaborators.liveness(leaver.node, squad.now_s) is Liveness.LOST
    transitions = [t for m in squad.members for t in m.transitions]
    durations = [t.duration_s for t in transitions if t.duration_s is not None]
    return Outcome(
        join_s=join_s,
        leave_s=leave_s,
        max_excess_s=squad.max_excess_s,
        longest_sync_s=max(durations, default=0.0),
        timeouts=sum(t.cause == "timeout" for t in transitions),
        episodes=sum(t.state is CoalitionState.SYNCHRONISING for t in transitions),
        frames_sent=squad.channel.stats().total.sent,
        frames_lost=squad.channel.stats().total.lost_total,
    )


def distribution(values: list[float]) -> str:
    ordered = sorted(values)
    p95 = ordered[max(0, math.ceil(0.95 * len(ordered)) - 1)]
    return f"median {statistics.median(ordered):6.0f} s  p95 {p95:6.0f} s  max {ordered[-1]:6.0f} s"


@pytest.mark.parametrize("base_loss", LOSSES, ids=lambda p: f"loss{int(p * 100)}")
@pytest.mark.parametrize("size", SIZES, ids=lambda n: f"squad{n}")
def test_squads_reach_consensus_on_their_size_joining_and_leaving(
    size: int, base_loss: float, record_property: Callable[[str, object], None]
) -> None:
    settings = Settings(size, base_loss)
    outcomes = [run_join_and_leave(settings, seed) for seed in range(SEEDS)]
    join = distribution([o.join_s for o in outcomes])
    leave = distribution([o.leave_s for o in outcomes])
    detected = distribution([o.leave_s - settings.member_timeout_s for o in outcomes])
    lost = sum(o.frames_lost for o in outcomes) / sum(o.frames_sent for o in outcomes)
    excess = max(o.max_excess_s for o in outcomes)
    longest = max(o.longest_sync_s for o in outcomes)
    report = (
        f"squad of {size}, {base_loss:.0%} loss, cycle {settings.cycle_s:.0f} s,"
        f" window {settings.consensus_window_s:.0f} s, member timeout"
        f" {settings.member_timeout_s:.0f} s, max sync {settings.max_sync_s:.0f} s,"
        f" {SEEDS} seeds, {lost:.1%} of receptions lost\n"
        f"  join  convergence: {join}\n"
        f"  leave convergence: {leave} (from the silence)\n"
        f"                     {detected} (after the member timeout)\n"
        f"  longest stay in sync after all beliefs agreed: {excess:.0f} s"
        f" (bound {settings.agreement_bound_s:.0f} s); longest synchronisation {longest:.0f} s;"
        f" {sum(o.episodes for o in outcomes)} episodes, {sum(o.timeouts for o in outcomes)}"
        " timeouts"
    )
    print(report)
    record_property("convergence", report)
    assert excess <= settings.agreement_bound_s, report
    assert longest <= settings.max_sync_s + SLOT_S, report
    assert all(o.timeouts == 0 for o in outcomes), report


# --------------------------------------------------------------------------- failures on the channel


def synchronisations(member: Member) -> list[CoalitionTransition]:
    return [t for t in member.transitions if t.state is CoalitionState.STEADY]


def test_a_member_that_goes_silent_while_the_squad_synchronises_does_not_hold_it() -> None:
    settings = Settings(6, 0.25)
    squad = Squad(settings, seed=3)
    for member in squad.members:
        squad.start(member)
    for _ in range(settings.size):  # one cycle: everyone spoke once, the squad is synchronising
        squad.tick()
    assert all(m.coalition.suspended for m in squad.members)
    ghost = squad.members[4]
    ghost.active = False
    limit_s = settings.member_timeout_s + 2 * settings.consensus_window_s + 2 * settings.cycle_s
    elapsed_s = squad.run_until_converged(squad.now_s, limit_s, hold_s=2 * settings.cycle_s)
    assert elapsed_s <= limit_s
    for member in squad.active():
        assert member.coalition.squad_size == 5
        assert all(t.cause != "timeout" for t in member.transitions)


def test_a_deaf_member_does_not_hold_the_squad_in_synchronisation() -> None:
    settings = Settings(4, 0.0)
    squad = Squad(settings, seed=1)
    deaf = squad.members[3]
    deaf.deaf = True  # its receiver is broken: it believes it is alone
    for member in squad.members[:3]:
        squad.start(member)
    squad.run_until_converged(0.0, settings.max_sync_s, hold_s=settings.cycle_s)
    squad.start(deaf)
    joined_s = squad.now_s
    while squad.now_s < joined_s + 3 * settings.max_sync_s:
        squad.tick()
    # hearing nothing, it hears no disagreement: it leaves after one window, alone
    [alone] = synchronisations(deaf)
    assert (alone.cause, alone.duration_s) == ("consensus", settings.consensus_window_s)
    assert deaf.coalition.squad_size == 1 and not deaf.coalition.suspended
    for member in squad.members[:3]:
        # its Syncs (size 1) kept the others synchronising; they leave a window after the last
        ended = synchronisations(member)[-1]
        assert ended.cause == "consensus"
        assert ended.time_s <= alone.time_s + settings.agreement_bound_s
        assert member.coalition.squad_size == 4  # they hear its Status
        assert not member.coalition.suspended


def test_a_squad_that_is_not_fully_connected_ends_by_timeout_and_does_not_flap() -> None:
    # a chain: 0 and 2 are out of each other's range, 1 hears both
    settings = Settings(3, 0.0, max_range_m=4000.0)
    positions = [(0.0, 0.0, 10.0), (3000.0, 0.0, 10.0), (6000.0, 0.0, 10.0)]
    squad = Squad(settings, seed=2, positions=positions)
    for member in squad.members:
        squad.start(member)
    while squad.now_s < 4 * settings.max_sync_s:
        squad.tick()
    assert [m.coalition.squad_size for m in squad.members] == [2, 3, 2]
    for member in squad.members:
        ended = synchronisations(member)
        assert [t.cause for t in ended] == ["timeout"], member.transitions
        assert ended[0].duration_s == pytest.approx(settings.max_sync_s, abs=SLOT_S)
        assert not member.coalition.suspended


# --------------------------------------------------------------------------- the state table, directly

PERIOD_S, WINDOW_S, TIMEOUT_S, MAX_S = 10.0, 30.0, 50.0, 200.0


def coalition(local_id: int = 1, **changes: Any) -> Coalition:
    values: dict[str, Any] = {
        "sync_period_s": PERIOD_S,
        "consensus_window_s": WINDOW_S,
        "member_timeout_s": TIMEOUT_S,
        "max_sync_s": MAX_S,
    }
    values.update(changes)
    return Coalition(local_id, 0b101, **values)


def sync(sender: int, size: int, synchronising: bool = True) -> dict[str, Any]:
    return {
        "sender": sender,
        "capability_bits": 1,
        "squad_size": size,
        "synchronising": synchronising,
    }


def test_an_instance_starts_synchronising_and_sends_a_sync_every_period() -> None:
    c = coalition()
    assert c.next_event_s() == -math.inf
    assert c.step(0.0) == [
        {"sender": 1, "capability_bits": 0b101, "squad_size": 1, "synchronising": True}
    ]
    assert c.suspended and c.state is CoalitionState.SYNCHRONISING
    assert c.step(5.0) == []
    assert len(c.step(10.0)) == 1
    assert c.next_event_s() == 20.0
    [entered] = c.take_transitions()
    assert (entered.cause, entered.state, entered.squad_size) == ("start", "synchronising", 1)


def test_alone_it_leaves_after_one_window_and_sends_nothing_more() -> None:
    c = coalition()
    c.step(0.0)
    c.step(29.0)
    assert c.suspended
    assert c.step(30.0) == []
    assert c.state is CoalitionState.STEADY and not c.suspended
    left = c.take_transitions()[-1]
    assert (left.cause, left.duration_s) == ("consensus", 30.0)
    assert c.step(100.0) == [] and c.next_event_s() == math.inf


def test_a_steady_instance_enters_on_a_new_member_or_a_mismatching_size_only() -> None:
    c = coalition(start_synchronising=False)
    c.on_heard(2, 0.0)
    assert c.suspended and c.squad_size == 2
    assert c.take_transitions()[0].cause == "new_member"
    c.step(30.0)
    assert not c.suspended
    c.on_sync(sync(2, 2), 31.0)  # agrees
    c.on_heard(2, 32.0)  # known member
    assert not c.suspended
    c.on_sync(sync(2, 3), 33.0)
    assert c.suspended
    assert c.take_transitions()[-1].cause == "size_mismatch"


def test_a_disagreement_restarts_the_window_and_an_agreement_does_not() -> None:
    c = coalition()
    c.step(0.0)
    c.on_heard(2, 0.0)
    c.on_sync(sync(2, 3), 20.0)
    c.on_sync(sync(2, 2), 40.0)
    c.step(49.0)
    assert c.suspended
    c.step(50.0)  # 30 s after the last disagreement
    assert not c.suspended


def test_a_change_of_belief_is_announced_at_once_and_restarts_the_window() -> None:
    c = coalition()
    assert c.step(0.0)[0]["squad_size"] == 1
    c.on_heard(2, 3.0)
    assert c.step(3.0) == [sync(1, 2) | {"capability_bits": 0b101}]
    assert c.step(12.0) == []  # the next one is due a period after the last
    assert len(c.step(13.0)) == 1
    c.step(32.0)
    assert c.suspended  # 29 s after the belief changed
    c.on_heard(2, 33.0)
    c.step(33.0)
    assert not c.suspended


def test_members_expire_after_the_timeout_and_their_loss_resynchronises() -> None:
    c = coalition(start_synchronising=False)
    c.on_heard(2, 0.0)
    c.on_heard(3, 0.0)
    c.step(30.0)
    assert not c.suspended and c.squad_size == 3
    assert c.next_event_s() == math.nextafter(50.0, math.inf)
    c.on_heard(2, 40.0)
    c.step(50.0)
    assert c.squad_size == 3  # silent for the timeout, not more
    assert c.step(50.5) == [sync(1, 2) | {"capability_bits": 0b101}]
    assert c.members() == {2: 40.0}
    assert c.take_transitions()[-1].cause == "member_expired"
    c.on_heard(3, 55.0)  # back again: a new member
    assert c.squad_size == 3
    c.step(90.0)
    assert not c.suspended
    c.on_heard(2, 90.0)  # heard again exactly at its timeout: it never left
    c.on_heard(3, 105.0)
    assert c.squad_size == 3 and not c.suspended


def test_a_synchronisation_ends_at_max_sync_and_a_holdoff_follows() -> None:
    c = coalition(holdoff_s=100.0)
    c.step(0.0)
    for t in range(0, 200, 10):
        c.on_sync(sync(2, 5), float(t))  # never agrees
        c.step(float(t))
    assert c.suspended
    c.step(200.0)
    assert not c.suspended
    left = c.take_transitions()[-1]
    assert (left.cause, left.duration_s) == ("timeout", 200.0)
    c.on_sync(sync(2, 5), 210.0)
    assert not c.suspended  # mismatches are ignored during the holdoff...
    c.on_heard(3, 220.0)
    assert c.suspended  # ...but a change of the own belief is not
    c.step(250.0)
    assert not c.suspended
    c.on_sync(sync(2, 5), 300.0)
    assert c.suspended  # the holdoff is over


def test_its_own_frames_are_ignored_and_the_size_is_capped() -> None:
    c = coalition(local_id=0)
    c.on_sync(sync(0, 9), 0.0)
    assert c.squad_size == 1 and c.reported_sizes() == {}
    for member in range(1, 70):  # beyond 6-bit ids: a squad on 7-bit ids (d2caf-wide)
        c.on_heard(member, 1.0)
    assert c.squad_size == 70 < MAX_SQUAD_SIZE  # the cap: what a Sync states at the widest ids
    c.set_capabilities(0b11)
    assert c.sync_message()["capability_bits"] == 0b11


def test_misuse_is_refused() -> None:
    c = coalition()
    c.step(10.0)
    with pytest.raises(UsageError, match="backwards"):
        c.step(9.0)
    with pytest.raises(UsageError, match="not a Sync"):
        c.on_sync({"sender": 2}, 10.0)
    with pytest.raises(UsageError, match="source"):
        c.on_heard(-1, 10.0)
    with pytest.raises(UsageError, match="capability_bits"):
        c.set_capabilities(-1)


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"sync_period_s": 0.0}, "sync_period_s"),
        ({"consensus_window_s": 5.0}, "consensus_window_s"),
        ({"member_timeout_s": 10.0}, "member_timeout_s"),
        ({"max_sync_s": 30.0}, "max_sync_s"),
        ({"max_sync_s": math.inf}, "max_sync_s"),
        ({"holdoff_s": -1.0}, "holdoff_s"),
    ],
)
def test_bad_settings_name_the_parameter(changes: dict[str, Any], name: str) -> None:
    with pytest.raises(ConfigError, match=f"^{name}: "):
        coalition(**changes)


# --------------------------------------------------------------------------- a property


@hypothesis.settings(deadline=None)
@given(
    size=st.integers(1, 6),
    joins=st.lists(st.integers(0, 8), min_size=6, max_size=6),
    lossy_rounds=st.integers(0, 30),
    loss=st.sampled_from([0.0, 0.25, 0.5, 0.75]),
    seed=st.integers(0, 2**16),
)
def test_whatever_is_lost_for_a_while_the_squad_agrees_once_the_link_is_clean(
    size: int, joins: list[int], lossy_rounds: int, loss: float, seed: int
) -> None:
    """A broadcast round per period, each member in turn; frames lost at random for a while.

    Once the losses stop, the squad converges within one round plus a window; at every moment
    after all beliefs agree nobody stays synchronising beyond a window and a round, and no
    synchronisation outlasts max_sync_s.
    """
    rng = random.Random(seed)
    period_s, window_s, timeout_s, max_s = 6.0, 18.0, 30.0, 60.0

    def observe(active: list[Coalition], t: float, since: float | None) -> float | None:
        # agreement is observed after every step and every frame, so none goes unseen
        if {m.squad_size for m in active} != {len(active)}:
            return None
        since = t if since is None else since
        for member in active:
            assert not member.suspended or t - since <= window_s + period_s
        return since

    members = [
        Coalition(
            n,
            n,
            sync_period_s=period_s,
            consensus_window_s=window_s,
            member_timeout_s=timeout_s,
            max_sync_s=max_s,
        )
        for n in range(size)
    ]
    clean_from_s = lossy_rounds * period_s
    last_join_s = max(joins[:size]) * period_s
    end_s = max(clean_from_s, last_join_s) + period_s + window_s + period_s
    agree_since: float | None = None
    t = 0.0
    step_s = period_s / size
    turn = 0
    transitions: list[CoalitionTransition] = []
    pending: dict[int, dict[str, Any]] = {}
    while t <= end_s + 2 * period_s:
        active = [m for m in members if joins[m.local_id] * period_s <= t]
        for member in active:
            syncs = member.step(t)
            if syncs:
                pending[member.local_id] = syncs[-1]  # it waits for the member's turn
            transitions += member.take_transitions()
        agree_since = observe(active, t, agree_since)
        speaker = members[turn % size]
        if speaker in active:
            frame = pending.pop(speaker.local_id, None) if speaker.suspended else None
            for member in active:
                if member is speaker or (t < clean_from_s and rng.random() < loss):
                    continue
                member.on_heard(speaker.local_id, t)
                if frame is not None:
                    member.on_sync(frame, t)
        agree_since = observe(active, t, agree_since)
        t += step_s
        turn += 1
    active = [m for m in members if joins[m.local_id] * period_s <= end_s]
    assert {m.squad_size for m in active} == {len(active)}
    assert not any(m.suspended for m in active)
    assert all(tr.duration_s is None or tr.duration_s <= max_s + step_s for tr in transitions)
