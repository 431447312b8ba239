"""Vehicle kinematics and energy of the simulator."""

from __future__ import annotations

import math

import pytest

from d2caf.errors import ConfigError
from d2caf_sitl.vehicle import Goal, Vehicle, VehicleSpec, VehicleState


def test_it_reaches_a_goal_within_the_arrival_radius_and_stops() -> None:
    vehicle = Vehicle()
    vehicle.go_to(Goal(300.0, 400.0, depth_m=20.0, hold=True))
    for _ in range(2000):
        vehicle.step(1.0)
        if vehicle.arrived:
            break
    assert vehicle.arrived
    assert vehicle.distance_to(300.0, 400.0) <= vehicle.spec.arrival_radius_m
    assert vehicle.state.depth_m == pytest.approx(20.0, abs=0.5)
    # 500 m at about 1.5 m/s, plus the turn and the slow approach
    assert 330 < vehicle.state.time_s < 600
    assert vehicle.state.distance_m == pytest.approx(500.0, rel=0.1)


def test_turn_and_depth_rates_are_limited() -> None:
    vehicle = Vehicle(VehicleSpec(max_turn_rate_dps=5.0, max_depth_rate_mps=0.25))
    vehicle.go_to(Goal(0.0, -1000.0, depth_m=100.0))  # dead astern, deep
    vehicle.step(10.0)
    turned = 180.0 - abs((vehicle.state.heading_deg - 180.0 + 180.0) % 360.0 - 180.0)
    assert turned == pytest.approx(50.0, abs=1e-6)
    assert vehicle.state.depth_m == pytest.approx(2.5)


def test_power_grows_with_the_cube_of_speed() -> None:
    spec = VehicleSpec(hotel_w=10.0, propulsion_w=40.0, cruise_speed_mps=1.0, max_speed_mps=2.0)
    assert spec.power_w(0.0) == 10.0
    assert spec.power_w(1.0) == 50.0
    assert spec.power_w(2.0) == 10.0 + 40.0 * 8
    vehicle = Vehicle(spec, VehicleState(energy_wh=100.0))
    vehicle.step(3600.0)  # no goal: hotel load only
    assert vehicle.state.energy_wh == pytest.approx(90.0)


def test_a_current_drifts_the_vehicle_and_energy_runs_out() -> None:
    vehicle = Vehicle(VehicleSpec(current_east_mps=0.1, battery_wh=1.0, hotel_w=3600.0))
    vehicle.step(10.0)
    assert vehicle.state.east_m == pytest.approx(1.0)
    assert vehicle.depleted and vehicle.energy_left_pct == 0.0
    vehicle.go_to(Goal(100.0, 0.0))
    vehicle.step(10.0)
    assert vehicle.state.speed_mps == 0.0  # no energy, no propulsion


@pytest.mark.parametrize("field", ["cruise_speed_mps", "battery_wh", "max_turn_rate_dps"])
def test_a_bad_spec_names_its_field(field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        VehicleSpec(**{field: -1.0})
    with pytest.raises(ConfigError, match="dt_s"):
        Vehicle().step(math.nan)
