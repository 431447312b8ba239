"""The acoustic channel model: loss rates, timing, half-duplex, collisions, blackouts, TDMA.

Statistical tests send N = 20,000 seeded frames per case and accept the delivered fraction if it
is within 4 standard deviations of the configured rate (for independent losses the binomial
sigma = sqrt(p (1 - p) / N), i.e. at most 0.0141 at p = 0.5; bursty losses are correlated from
frame to frame, so their sigma is widened by the chain's autocorrelation, see
:func:`markov_sigma`). With a fixed seed each test is deterministic; 4 sigma means a correct
model fails for fewer than 1 seed in 15,000.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.errors import ConfigError, TransportError
from d2caf_sitl.channel import (
    LOSS_CAUSES,
    MICROMODEM_RATES,
    AcousticChannel,
    Blackout,
    ChannelConfig,
    Delivery,
    GilbertElliott,
    ModemRate,
    RangeLoss,
    TdmaSchedule,
    channel_config_from_mapping,
)

N_FRAMES = 20_000
SIGMAS = 4.0
SPACING_S = 10.0  # between frames: longer than air time plus delay, so frames never overlap
NO_RANDOM_LOSS = RangeLoss(base_loss=0.0, range_50_m=1e6, width_m=1.0)  # 0 below ~990 km


def two_nodes(config: ChannelConfig, range_m: float, seed: int = 7) -> AcousticChannel:
    channel = AcousticChannel(config, seed=seed)
    channel.set_position(0, 0.0, 0.0)
    channel.set_position(1, range_m, 0.0)
    return channel


def run_frames(channel: AcousticChannel, n: int = N_FRAMES) -> list[Delivery]:
    deliveries: list[Delivery] = []
    for i in range(n):
        now = i * SPACING_S
        deliveries += channel.poll(now)
        channel.transmit(0, b"\x55" * 32, now)
    deliveries += channel.poll(n * SPACING_S + 100.0)
    return deliveries


def binomial_sigma(p: float, n: int) -> float:
    return math.sqrt(p * (1.0 - p) / n)


def markov_sigma(p_range: float, burst: GilbertElliott, n: int) -> float:
    """Sigma of the loss fraction when burst losses follow a stationary Gilbert-Elliott chain.

    Loss indicators X_i are correlated through the state: Cov(X_i, X_i+k) =
    (1 - p_range)^2 (loss_bad - loss_good)^2 pi_good pi_bad lambda^k with lambda = 1 - p_gb -
    p_bg, so Var(mean) ~ [p (1 - p) + 2 (1 - p_range)^2 (lb - lg)^2 pi_g pi_b lambda / (1 -
    lambda)] / n.
    """
    p = 1.0 - (1.0 - p_range) * (1.0 - burst.stationary_loss)
    pi_bad = burst.stationary_bad
    lam = 1.0 - burst.p_good_to_bad - burst.p_bad_to_good
    spread = (1.0 - p_range) ** 2 * (burst.loss_bad - burst.loss_good) ** 2
    correlated = 2.0 * spread * (1.0 - pi_bad) * pi_bad * lam / (1.0 - lam)
    return math.sqrt((p * (1.0 - p) + correlated) / n)


# --------------------------------------------------------------------------- rates table


def test_rate_0_is_80_bps_one_32_byte_frame_of_3_2_s() -> None:
    rate = MICROMODEM_RATES[0]
    assert (rate.bitrate_bps, rate.frame_bytes, rate.frames_per_packet) == (80.0, 32, 1)
    assert rate.modulation == "FH-FSK"
    assert AcousticChannel(ChannelConfig(rate=0)).air_time_s(32) == pytest.approx(3.2, abs=1e-12)


def test_psk_rates_frames_and_sizes() -> None:
    assert sorted(MICROMODEM_RATES) == [0, 1, 2, 3, 4, 5, 6]
    frames = [MICROMODEM_RATES[r].frames_per_packet for r in range(1, 7)]
    sizes = [MICROMODEM_RATES[r].frame_bytes for r in range(1, 7)]
    assert frames == [3, 3, 2, 2, 8, 6]
    assert sizes == [64, 64, 256, 256, 256, 32]
    assert all(MICROMODEM_RATES[r].modulation.startswith("PSK") for r in range(1, 7))
    assert MICROMODEM_RATES[6].bitrate_bps == MICROMODEM_RATES[2].bitrate_bps  # one coding
    bitrates = [MICROMODEM_RATES[r].bitrate_bps for r in range(6)]
    assert bitrates == sorted(bitrates) and bitrates[0] == 80.0 and bitrates[5] >= 5000.0
    for number, rate in MICROMODEM_RATES.items():
        assert rate.rate == number
        # Every Micro-Modem packet lasts about 3 s: full packet bits over the burst rate.
        packet_s = 8 * rate.frame_bytes * rate.frames_per_packet / rate.bitrate_bps
        assert 2.5 <= packet_s <= 3.5, (number, packet_s)


def test_air_time_padding_and_acquisition() -> None:
    padded = AcousticChannel(ChannelConfig(rate=0))
    assert padded.air_time_s(1) == padded.air_time_s(32)
    exact = AcousticChannel(ChannelConfig(rate=0, pad_to_frame=False, acquisition_s=0.5))
    assert exact.air_time_s(10) == pytest.approx(0.5 + 80 / 80.0)
    custom = AcousticChannel(ChannelConfig(rate=ModemRate(9, 1000.0, 100, 1, "test")))
    assert custom.air_time_s(100) == pytest.approx(0.8)


# --------------------------------------------------------------------------- loss rates


@pytest.mark.parametrize("range_m", [500.0, 3000.0, 3600.0])
def test_range_loss_rate_matches_the_curve(range_m: float) -> None:
    loss = RangeLoss(base_loss=0.05, range_50_m=3000.0, width_m=400.0)
    channel = two_nodes(ChannelConfig(loss=loss), range_m)
    delivered = len(run_frames(channel))
    p = loss.probability(range_m)
    tolerance = SIGMAS * binomial_sigma(p, N_FRAMES)  # 0.0062 at 500 m, 0.0137 at 3 km
    assert abs((1.0 - delivered / N_FRAMES) - p) <= tolerance
    stats = channel.stats().links[(0, 1)]
    assert stats.lost["range"] == N_FRAMES - delivered
    assert stats.sent == N_FRAMES and stats.pending == 0


def test_range_curve_shape() -> None:
    loss = RangeLoss(base_loss=0.1, range_50_m=2000.0, width_m=250.0)
    assert loss.probability(2000.0) == pytest.approx(0.1 + 0.9 * 0.5)
    assert RangeLoss(0.0, 2000.0, 250.0).probability(2000.0) == pytest.approx(0.5)
    assert loss.probability(0.0) == pytest.approx(0.1, abs=1e-3)
    assert loss.probability(1e9) == 1.0
    samples = [loss.probability(r) for r in range(0, 6000, 100)]
    assert samples == sorted(samples)


def test_beyond_max_range_nothing_arrives() -> None:
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS, max_range_m=1000.0), 1000.5)
    assert run_frames(channel, 50) == []
    assert channel.stats().links[(0, 1)].lost["out_of_range"] == 50


BURSTS = [
    GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.3, loss_good=0.01, loss_bad=0.9),
    GilbertElliott(p_good_to_bad=0.2, p_bad_to_good=0.2, loss_good=0.0, loss_bad=1.0),
]


@pytest.mark.parametrize("burst", BURSTS)
def test_gilbert_elliott_stationary_loss_rate(burst: GilbertElliott) -> None:
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS, burst=burst), 100.0)
    delivered = len(run_frames(channel))
    tolerance = SIGMAS * markov_sigma(0.0, burst, N_FRAMES)  # 0.020 and 0.028
    assert abs((1.0 - delivered / N_FRAMES) - burst.stationary_loss) <= tolerance
    assert channel.stats().links[(0, 1)].lost["burst"] == N_FRAMES - delivered


def test_range_and_burst_combine_as_independent_losses() -> None:
    loss = RangeLoss(base_loss=0.2, range_50_m=1e6, width_m=1.0)
    burst = BURSTS[0]
    channel = two_nodes(ChannelConfig(loss=loss, burst=burst), 100.0)
    delivered = len(run_frames(channel))
    p_range = loss.probability(100.0)
    expected = 1.0 - (1.0 - p_range) * (1.0 - burst.stationary_loss)
    tolerance = SIGMAS * markov_sigma(p_range, burst, N_FRAMES)
    assert abs((1.0 - delivered / N_FRAMES) - expected) <= tolerance
    lost = channel.stats().links[(0, 1)].lost
    assert lost["range"] + lost["burst"] == N_FRAMES - delivered and lost["burst"] > 0


def test_bursty_losses_come_in_runs() -> None:
    burst = GilbertElliott(p_good_to_bad=0.01, p_bad_to_good=0.1, loss_good=0.0, loss_bad=1.0)
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS, burst=burst), 100.0)
    got = {round(d.sent_s / SPACING_S) for d in run_frames(channel, 5000)}
    lost = [i not in got for i in range(5000)]
    runs = sum(1 for i in range(1, 5000) if lost[i] and not lost[i - 1])
    # Mean run length 1 / p_bad_to_good = 10 frames; independent losses would give ~1.
    assert sum(lost) / max(runs, 1) > 5


# --------------------------------------------------------------------------- timing


def test_arrival_is_range_over_sound_speed_plus_air_time_exactly() -> None:
    channel = AcousticChannel(ChannelConfig(loss=NO_RANDOM_LOSS), seed=1)
    channel.set_position(0, 0.0, 0.0, 10.0)
    channel.set_position(1, 900.0, 1200.0, 10.0)  # 1500 m: 1.0 s
    channel.set_position(2, 0.0, 0.0, 760.0)  # 750 m straight down: 0.5 s
    air_s = channel.air_time_s(20)
    channel.transmit(0, b"a" * 20, 100.0)
    assert channel.next_event_s() == 100.0 + 750.0 / 1500.0 + air_s
    assert channel.poll(100.0 + 750.0 / 1500.0 + air_s - 1e-9) == []
    deliveries = channel.poll(200.0)
    assert [(d.destination, d.arrival_s) for d in deliveries] == [
        (2, 100.0 + 0.5 + 3.2),
        (1, 100.0 + 1.0 + 3.2),
    ]
    assert all(d.sent_s == 100.0 and d.source == 0 and d.data == b"a" * 20 for d in deliveries)
    assert channel.next_event_s() is None


def test_a_delivery_is_final_only_at_its_arrival() -> None:
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS), 1500.0)
    channel.transmit(0, b"x", 0.0)
    arrival = channel.next_event_s()
    assert arrival is not None
    assert channel.poll(arrival - 1e-6) == []
    assert [d.arrival_s for d in channel.poll(arrival)] == [arrival]
    assert channel.poll(arrival + 100.0) == []


# --------------------------------------------------------------------------- physics


def line_of_three(config: ChannelConfig) -> AcousticChannel:
    """Nodes 0 and 2 are 1500 m either side of node 1 (3 km apart)."""
    channel = AcousticChannel(config, seed=3)
    channel.set_position(0, -1500.0, 0.0)
    channel.set_position(1, 0.0, 0.0)
    channel.set_position(2, 1500.0, 0.0)
    return channel


def test_collisions_lose_both_frames() -> None:
    channel = line_of_three(ChannelConfig(loss=NO_RANDOM_LOSS))
    channel.transmit(0, b"from 0", 0.0)
    channel.transmit(2, b"from 2", 1.0)  # both reach node 1 within [1, 5.2]
    got = channel.poll(100.0)
    assert [d for d in got if d.destination == 1] == []
    stats = channel.stats().links
    assert stats[(0, 1)].lost["collision"] == 1 and stats[(2, 1)].lost["collision"] == 1


def test_frames_that_touch_but_do_not_overlap_both_arrive() -> None:
    channel = line_of_three(ChannelConfig(loss=NO_RANDOM_LOSS))
    channel.transmit(0, b"from 0", 0.0)  # at node 1 over [1.0, 4.2]
    channel.transmit(2, b"from 2", 3.2)  # at node 1 over [4.2, 7.4]
    assert sorted(d.source for d in channel.poll(100.0) if d.destination == 1) == [0, 2]


def test_a_node_does_not_hear_while_it_transmits() -> None:
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS), 1500.0)
    channel.transmit(0, b"to 1", 0.0)  # at node 1 over [1.0, 4.2]
    channel.transmit(1, b"to 0", 4.0)  # node 1 sends over [4.0, 7.2]: deaf from 4.0
    got = channel.poll(100.0)
    assert [(d.source, d.destination) for d in got] == [(1, 0)]
    assert channel.stats().links[(0, 1)].lost["half_duplex"] == 1


def test_half_duplex_also_applies_to_frames_sent_after_the_transmission_started() -> None:
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS), 150.0)
    channel.transmit(1, b"long", 0.0)  # node 1 busy over [0, 3.2]
    channel.transmit(0, b"late", 0.5)  # at node 1 over [0.6, 3.8]
    got = channel.poll(100.0)
    assert [(d.source, d.destination) for d in got] == []  # node 0 was sending too
    assert channel.stats().total.lost["half_duplex"] == 2


def test_a_node_cannot_start_a_frame_while_sending_one() -> None:
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS), 100.0)
    channel.transmit(0, b"one", 0.0)
    assert channel.next_transmit_s(0, 1.0) == pytest.approx(3.2)
    with pytest.raises(TransportError, match="still transmitting"):
        channel.transmit(0, b"two", 1.0)
    channel.transmit(0, b"two", channel.next_transmit_s(0, 1.0))


# --------------------------------------------------------------------------- blackouts


def test_nothing_is_delivered_during_a_blackout() -> None:
    blackouts = (
        Blackout(93.0, 200.0),  # everyone
        Blackout(300.0, 400.0, frozenset({1})),  # only node 1
    )
    channel = two_nodes(ChannelConfig(loss=NO_RANDOM_LOSS, blackouts=blackouts), 1500.0)
    deliveries = run_frames(channel, 60)  # a frame every 10 s from t = 0 to 590
    assert deliveries
    for d in deliveries:
        assert not any(b.overlaps(d.sent_s, d.arrival_s) for b in blackouts)
    # Frames take 4.2 s from first bit sent to last bit heard: those sent at 90..190 (the one
    # at 90 is still arriving at 93) and 300..390 are lost.
    assert channel.stats().links[(0, 1)].lost["blackout"] == 11 + 10
    assert len(deliveries) == 60 - 21
    assert channel.in_blackout(1, 350.0) and not channel.in_blackout(0, 350.0)


def test_a_blacked_out_source_reaches_nobody() -> None:
    blackouts = (Blackout(0.0, 50.0, frozenset({0})),)
    channel = line_of_three(ChannelConfig(loss=NO_RANDOM_LOSS, blackouts=blackouts))
    channel.transmit(0, b"dark", 10.0)
    channel.transmit(2, b"lit", 20.0)
    assert sorted((d.source, d.destination) for d in channel.poll(100.0)) == [(2, 1)]
    assert channel.stats().links[(2, 0)].lost["blackout"] == 1
    # Dark while it starts sending, lit again before the sound reaches anyone: still lost.
    brief = line_of_three(
        ChannelConfig(loss=NO_RANDOM_LOSS, blackouts=(Blackout(0.0, 10.5, frozenset({0})),))
    )
    brief.transmit(0, b"dark start", 10.0)  # reaches node 1 over [11.0, 14.2]
    assert brief.poll(100.0) == []


# --------------------------------------------------------------------------- TDMA


TDMA = TdmaSchedule(slot_s=10.0, order=(0, 1, 2), guard_s=2.0)


def test_tdma_slots_and_next_slot_start() -> None:
    assert TDMA.cycle_s == 30.0
    assert TDMA.next_slot_start(1, 0.0) == 10.0
    assert TDMA.next_slot_start(1, 10.0) == 10.0
    assert TDMA.next_slot_start(1, 10.5) == 40.0
    assert TDMA.next_slot_start(0, 29.9) == 30.0
    assert TDMA.may_start(1, 10.0) and TDMA.may_start(1, 17.99)
    assert not TDMA.may_start(1, 18.0)  # in the guard
    assert not TDMA.may_start(1, 9.99) and not TDMA.may_start(1, 20.0)
    twice = TdmaSchedule(slot_s=5.0, order=(0, 1, 0, 2))
    assert twice.next_slot_start(0, 1.0) == 10.0 and twice.next_slot_start(0, 11.0) == 20.0


def test_tdma_refuses_frames_outside_the_slot() -> None:
    channel = line_of_three(ChannelConfig(loss=NO_RANDOM_LOSS, tdma=TDMA))
    with pytest.raises(TransportError, match="TDMA slot"):
        channel.transmit(1, b"early", 5.0)
    assert channel.next_transmit_s(1, 5.0) == 10.0
    assert channel.next_transmit_s(1, 12.0) == 12.0
    assert channel.next_transmit_s(1, 18.5) == 40.0
    channel.transmit(1, b"in slot", 12.0)
    with pytest.raises(TransportError, match="TDMA slot"):
        channel.transmit(1, b"guard", 19.0)
    with pytest.raises(TransportError, match="no slot"):
        channel.next_transmit_s(7, 0.0)
    lenient = line_of_three(ChannelConfig(loss=NO_RANDOM_LOSS, tdma=TDMA, strict_tdma=False))
    lenient.transmit(1, b"early", 5.0)
    assert lenient.stats().transmissions == 1


@given(
    slot_s=st.floats(0.5, 60.0),
    members=st.integers(1, 6),
    now_s=st.floats(0.0, 1e6),
    guard_fraction=st.floats(0.0, 0.9),
)
def test_next_transmit_time_is_always_accepted(
    slot_s: float, members: int, now_s: float, guard_fraction: float
) -> None:
    tdma = TdmaSchedule(slot_s, tuple(range(members)), guard_s=slot_s * guard_fraction)
    node = members - 1
    start = tdma.next_slot_start(node, now_s)
    assert now_s <= start <= now_s + tdma.cycle_s + 1e-6 * max(1.0, now_s)
    assert tdma.may_start(node, start)
    channel = AcousticChannel(ChannelConfig(loss=NO_RANDOM_LOSS, tdma=tdma))
    channel.set_position(node, 0.0, 0.0)
    when = channel.next_transmit_s(node, now_s)
    assert when >= now_s
    channel.transmit(node, b"ok", when)


# --------------------------------------------------------------------------- refusals


def test_refusals() -> None:
    channel = two_nodes(ChannelConfig(rate=0), 100.0)
    with pytest.raises(TransportError, match="33 bytes"):
        channel.transmit(0, b"x" * 33, 0.0)
    with pytest.raises(TransportError):
        channel.transmit(0, b"", 0.0)
    with pytest.raises(TransportError, match="no position"):
        channel.transmit(5, b"x", 0.0)
    channel.transmit(1, b"x" * 32, 10.0)
    with pytest.raises(TransportError, match="backwards"):
        channel.poll(9.0)
    rate5 = two_nodes(ChannelConfig(rate=5), 100.0)
    rate5.transmit(0, b"x" * 256, 0.0)


# --------------------------------------------------------------------------- determinism


def lossy_run(seed: int, extra_node: bool = False) -> tuple[list[Delivery], object]:
    config = ChannelConfig(
        loss=RangeLoss(base_loss=0.3, range_50_m=2000.0, width_m=300.0), burst=BURSTS[0]
    )
    channel = two_nodes(config, 1800.0, seed=seed)
    if extra_node:
        channel.set_position(2, 50_000.0, 0.0)  # out of range: no collisions, its own links
    deliveries = [d for d in run_frames(channel, 500) if d.destination == 1]
    return deliveries, channel.stats().links[(0, 1)]


def test_same_seed_same_deliveries() -> None:
    first, first_stats = lossy_run(11)
    second, second_stats = lossy_run(11)
    assert first == second and first_stats == second_stats
    other, _ = lossy_run(12)
    assert [d.sent_s for d in other] != [d.sent_s for d in first]


def test_each_link_draws_from_its_own_stream() -> None:
    assert lossy_run(11) == lossy_run(11, extra_node=True)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("build", "field_name"),
    [
        (lambda: RangeLoss(base_loss=1.0), "base_loss"),
        (lambda: RangeLoss(range_50_m=0.0), "range_50_m"),
        (lambda: RangeLoss(width_m=-1.0), "width_m"),
        (lambda: GilbertElliott(p_good_to_bad=0.0), "p_good_to_bad"),
        (lambda: GilbertElliott(p_bad_to_good=1.5), "p_bad_to_good"),
        (lambda: GilbertElliott(loss_bad=-0.1), "loss_bad"),
        (lambda: GilbertElliott(loss_good=math.nan), "loss_good"),
        (lambda: TdmaSchedule(slot_s=0.0, order=(0,)), "slot_s"),
        (lambda: TdmaSchedule(slot_s=10.0, order=()), "order"),
        (lambda: TdmaSchedule(slot_s=10.0, order=(0,), guard_s=10.0), "guard_s"),
        (lambda: Blackout(10.0, 5.0), "end_s"),
        (lambda: Blackout(math.inf, 5.0), "start_s"),
        (lambda: Blackout(0.0, 5.0, frozenset()), "nodes"),
        (lambda: ChannelConfig(rate=9), "rate"),
        (lambda: ChannelConfig(sound_speed_mps=0.0), "sound_speed_mps"),
        (lambda: ChannelConfig(max_range_m=-5.0), "max_range_m"),
        (lambda: ChannelConfig(acquisition_s=-1.0), "acquisition_s"),
        (lambda: ModemRate(0, 0.0, 32, 1, "x"), "bitrate_bps"),
        (lambda: ModemRate(0, 80.0, 0, 1, "x"), "frame_bytes"),
    ],
)
def test_config_errors_name_the_field(build: object, field_name: str) -> None:
    assert callable(build)
    with pytest.raises(ConfigError, match=rf"^{field_name}: "):
        build()


@pytest.mark.parametrize(
    ("document", "path"),
    [
        ({"loss": {"range_50_m": -1}}, "loss.range_50_m"),
        ({"burst": {"loss_bad": 2}}, "burst.loss_bad"),
        ({"tdma": {"slot_s": 10, "order": [0, 1], "guard_s": 20}}, "tdma.guard_s"),
        (
            {"blackouts": [{"start_s": 0, "end_s": 1}, {"start_s": 5, "end_s": 1}]},
            "blackouts[1].end_s",
        ),
        ({"loss": {"range_50": 1}}, "loss.range_50"),
        ({"rate": 7}, "rate"),
        ({"colour": "blue"}, "colour"),
    ],
)
def test_config_from_mapping_names_the_key_path(document: dict[str, object], path: str) -> None:
    with pytest.raises(ConfigError, match=rf"^here: {re.escape(path)}: "):
        channel_config_from_mapping(document, where="here")


def test_config_from_mapping_names_every_problem_at_once() -> None:
    document = {
        "rate": 9,
        "loss": {"width_m": 0},
        "tdma": {"slot_s": 0, "order": [1, 70_000]},
        "blackouts": [{"start_s": 5, "end_s": 1, "nodes": [1, "x"]}],
        "colour": "blue",
    }
    with pytest.raises(ConfigError) as refused:
        channel_config_from_mapping(document, where="here.yaml")
    lines = str(refused.value).splitlines()
    assert all(line.startswith("here.yaml: ") for line in lines)
    assert sorted(line.split(": ")[1] for line in lines) == [
        "blackouts[0].end_s",
        "blackouts[0].nodes[1]",
        "colour",
        "loss.width_m",
        "rate",
        "tdma.order[1]",
        "tdma.slot_s",
    ]


def test_config_from_mapping_builds_everything() -> None:
    config = channel_config_from_mapping(
        {
            "rate": 1,
            "loss": {"base_loss": 0.1, "range_50_m": 2500, "width_m": 300},
            "burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.5},
            "tdma": {"slot_s": 15, "order": [1, 2, 3]},
            "blackouts": [{"start_s": 60, "end_s": 120, "nodes": [2]}, {"start_s": 0, "end_s": 1}],
            "max_range_m": 4000,
        }
    )
    assert config.modem.frame_bytes == 64 and config.tdma == TdmaSchedule(15, (1, 2, 3))
    assert config.blackouts[0].nodes == frozenset({2}) and config.blackouts[1].nodes is None
    assert config.burst == GilbertElliott(0.1, 0.5)
    assert channel_config_from_mapping({}) == ChannelConfig()


# --------------------------------------------------------------------------- properties


@dataclass(frozen=True)
class Sent:
    node: int
    sent_s: float
    air_s: float


def oracle(
    channel: AcousticChannel, config: ChannelConfig, sent: list[Sent]
) -> set[tuple[int, int, float]]:
    """What the module docstring says is delivered when no frame is lost at random."""
    nodes = sorted({0, 1, 2, 3})
    receptions: dict[int, list[tuple[int, float, float, float]]] = {n: [] for n in nodes}
    for s in sent:
        for d in nodes:
            range_m = channel.range_m(s.node, d)
            if d != s.node and range_m <= config.max_range_m:
                start = s.sent_s + range_m / config.sound_speed_mps
                receptions[d].append((s.node, s.sent_s, start, start + s.air_s))
    delivered = set()
    for d, arriving in receptions.items():
        own = [(s.sent_s, s.sent_s + s.air_s) for s in sent if s.node == d]
        for i, (source, sent_s, start, end) in enumerate(arriving):
            if any(
                (b.affects(source) or b.affects(d)) and b.overlaps(sent_s, end)
                for b in config.blackouts
            ):
                continue
            if any(a < end and start < b for a, b in own):
                continue
            if any(j != i and o[2] < end and start < o[3] for j, o in enumerate(arriving)):
                continue
            delivered.add((source, d, sent_s))
    return delivered


positions = st.tuples(st.floats(-3000, 3000), st.floats(-3000, 3000), st.floats(0, 200))
schedules = st.lists(
    st.tuples(st.integers(0, 3), st.floats(0.0, 8.0), st.integers(1, 32), st.booleans()),
    max_size=25,
)
blackout_lists = st.lists(
    st.tuples(st.floats(0.0, 100.0), st.floats(0.5, 30.0), st.sampled_from([None, 0, 1, 2, 3])),
    max_size=2,
)


@given(
    places=st.lists(positions, min_size=4, max_size=4),
    schedule=schedules,
    raw_blackouts=blackout_lists,
    pad=st.booleans(),
)
def test_the_channel_does_what_its_model_says(
    places: list[tuple[float, float, float]],
    schedule: list[tuple[int, float, int, bool]],
    raw_blackouts: list[tuple[float, float, int | None]],
    pad: bool,
) -> None:
    blackouts = tuple(
        Blackout(start, start + length, None if who is None else frozenset({who}))
        for start, length, who in raw_blackouts
    )
    config = ChannelConfig(
        loss=NO_RANDOM_LOSS, blackouts=blackouts, max_range_m=5000.0, pad_to_frame=pad
    )
    channel = AcousticChannel(config, seed=0)
    for node, (east, north, depth) in enumerate(places):
        channel.set_position(node, east, north, depth)
    sent: list[Sent] = []
    deliveries: list[Delivery] = []
    now = 0.0
    for node, wait_s, nbytes, poll_first in schedule:
        now += wait_s
        if poll_first:
            deliveries += channel.poll(now)
        start = channel.next_transmit_s(node, now)
        deliveries += channel.poll(start)
        now = start
        channel.transmit(node, bytes(nbytes), now)
        sent.append(Sent(node, now, channel.air_time_s(nbytes)))
    deliveries += channel.poll(now + 100.0)

    assert {(d.source, d.destination, d.sent_s) for d in deliveries} == oracle(
        channel, config, sent
    )
    arrivals = [d.arrival_s for d in deliveries]
    assert arrivals == sorted(arrivals)
    air = {(s.node, s.sent_s): s.air_s for s in sent}
    for d in deliveries:
        air_s = air[(d.source, d.sent_s)]
        range_m = channel.range_m(d.source, d.destination)
        assert d.arrival_s == d.sent_s + range_m / 1500.0 + air_s
        start = d.arrival_s - air_s
        # Never to a transmitting node, never during a blackout, never two at once.
        for s in sent:
            if s.node == d.destination:
                assert not (s.sent_s < d.arrival_s - 1e-9 and start + 1e-9 < s.sent_s + s.air_s)
        for b in blackouts:
            if b.affects(d.source) or b.affects(d.destination):
                assert not b.overlaps(d.sent_s + 1e-9, d.arrival_s - 1e-9)
    stats = channel.stats()
    assert stats.transmissions == len(sent)
    assert stats.total.pending == 0 and stats.total.delivered == len(deliveries)
    for link in [*stats.links.values(), stats.total]:
        assert link.sent == link.delivered + link.lost_total + link.pending
        assert set(link.lost) == set(LOSS_CAUSES)


@given(
    seed=st.integers(0, 2**32),
    schedule=st.lists(st.tuples(st.integers(0, 2), st.floats(0.0, 20.0)), max_size=30),
)
def test_same_seed_same_outcome_for_any_schedule(
    seed: int, schedule: list[tuple[int, float]]
) -> None:
    def run() -> tuple[list[Delivery], object]:
        config = ChannelConfig(loss=RangeLoss(0.3, 1500.0, 300.0), burst=BURSTS[1])
        channel = AcousticChannel(config, seed=seed)
        for node in range(3):
            channel.set_position(node, 700.0 * node, 0.0)
        got: list[Delivery] = []
        now = 0.0
        for node, wait_s in schedule:
            now = channel.next_transmit_s(node, now + wait_s)
            got += channel.poll(now)
            channel.transmit(node, b"frame", now)
        got += channel.poll(now + 100.0)
        return got, channel.stats()

    assert run() == run()


class _PruneAlways(AcousticChannel):
    """The channel as it was before it remembered when there is something to prune."""

    def _advance(self, now_s: float) -> None:
        self._prune_s = -math.inf
        super()._advance(now_s)


@given(
    seed=st.integers(0, 2**32),
    schedule=st.lists(
        st.tuples(st.integers(0, 3), st.floats(0.0, 12.0), st.integers(1, 32), st.booleans()),
        max_size=30,
    ),
)
def test_pruning_only_when_something_ended_changes_nothing(
    seed: int, schedule: list[tuple[int, float, int, bool]]
) -> None:
    def run(kind: type[AcousticChannel]) -> tuple[list[Delivery], object, list[float]]:
        config = ChannelConfig(loss=RangeLoss(0.3, 1500.0, 300.0), burst=BURSTS[1])
        channel = kind(config, seed=seed)
        for node in range(4):
            channel.set_position(node, 500.0 * node, 100.0 * (node % 2))
        got: list[Delivery] = []
        asked: list[float] = []
        now = 0.0
        for node, wait_s, nbytes, poll_first in schedule:
            now += wait_s
            if poll_first:
                got += channel.poll(now)
            start = channel.next_transmit_s(node, now)
            asked.append(start)
            got += channel.poll(start)
            now = start
            channel.transmit(node, bytes(nbytes), now)
        got += channel.poll(now + 100.0)
        return got, channel.stats(), asked

    assert run(AcousticChannel) == run(_PruneAlways)
