"""The CAN stub's frames: bytes kept for values said again are the bytes cantools encodes."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from d2caf_sitl.can_vehicle import CanVehicle
from d2caf_sitl.vehicle import Vehicle, VehicleSpec, VehicleState

STUB = CanVehicle(None, vehicle=Vehicle(VehicleSpec(), VehicleState()))
NAMES = ("NAV", "POWER", "GUIDANCE", "HEARTBEAT")
SIGNALS = sorted({s.name for n in NAMES for s in STUB.db.get_message_by_name(n).signals})

value = st.one_of(
    st.floats(-1e6, 1e6, allow_nan=False),
    st.sampled_from([0.0, -0.0, 1.0, math.nan, math.inf, -math.inf]),
)
# a frame's values: a few of a small set, so that frames repeat what an earlier one said
frames = st.lists(
    st.tuples(
        st.sampled_from(NAMES),
        st.dictionaries(st.sampled_from(SIGNALS), value, max_size=3),
        st.integers(0, 3),
    ),
    max_size=30,
)


def _fresh(name: str, values: dict[str, float]) -> bytes:
    message = STUB.db.get_message_by_name(name)
    clamped = {}
    for sig in message.signals:
        v = values.get(sig.name, 0.0)
        v = 0.0 if not math.isfinite(v) else v
        if sig.minimum is not None:
            v = max(float(sig.minimum), v)
        if sig.maximum is not None:
            v = min(float(sig.maximum), v)
        clamped[sig.name] = v
    return bytes(message.encode(clamped, scaling=True, padding=False, strict=False))


# each example encodes up to 120 frames twice with cantools: 200 examples cover the repeats
@settings(max_examples=200)
@given(frames)
def test_every_frame_carries_what_cantools_encodes_for_its_values(
    plan: list[tuple[str, dict[str, float], int]],
) -> None:
    stub = CanVehicle(None, vehicle=Vehicle(VehicleSpec(), VehicleState()))
    for name, values, repeats in plan:
        for _ in range(1 + repeats):
            frame = stub._frame(name, values)
            assert bytes(frame.data) == _fresh(name, values)
            frame.data[:] = bytes(len(frame.data))  # a receiver's changes stay its own
