"""Vehicle kinematics and energy for the simulator: what every vehicle stub flies on.

A :class:`Vehicle` moves in the horizontal plane plus depth, towards one guidance goal at a time
(go to a point at a speed, hold a point, or stop), within its speed, turn-rate and depth-rate
limits, drifted by an optional water current. Energy: a hotel load plus propulsion growing with
the cube of the speed through the water, ``P = hotel_w + propulsion_w * (speed / cruise)**3``.
It is sans-I/O and deterministic: :meth:`Vehicle.step` advances it by ``dt_s`` of simulated time.
Positions are east/north metres from the scenario's datum, depth metres down, heading degrees
clockwise from north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from d2caf.errors import ConfigError

__all__ = ["Goal", "Vehicle", "VehicleSpec", "VehicleState"]


@dataclass(frozen=True)
class VehicleSpec:
    """What a vehicle can do; defaults are those of a small AUV (REMUS 100 class)."""

    cruise_speed_mps: float = 1.5
    max_speed_mps: float = 2.5
    max_turn_rate_dps: float = 10.0
    max_depth_rate_mps: float = 0.5
    acceleration_mps2: float = 0.2
    hotel_w: float = 15.0
    propulsion_w: float = 30.0
    """Propulsion power at cruise speed; it grows with the cube of the speed."""
    battery_wh: float = 1000.0
    arrival_radius_m: float = 3.0
    current_east_mps: float = 0.0
    current_north_mps: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "cruise_speed_mps",
            "max_speed_mps",
            "max_turn_rate_dps",
            "max_depth_rate_mps",
            "acceleration_mps2",
            "battery_wh",
            "arrival_radius_m",
        ):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"{name}: {value!r} is not a positive number")
        if self.cruise_speed_mps > self.max_speed_mps:
            raise ConfigError(f"cruise_speed_mps: {self.cruise_speed_mps} is above max_speed_mps")
        for name in ("hotel_w", "propulsion_w"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: {getattr(self, name)} is negative")

    def power_w(self, speed_mps: float) -> float:
        return self.hotel_w + self.propulsion_w * (speed_mps / self.cruise_speed_mps) ** 3


@dataclass(frozen=True)
class VehicleState:
    time_s: float = 0.0
    east_m: float = 0.0
    north_m: float = 0.0
    depth_m: float = 0.0
    heading_deg: float = 0.0
    speed_mps: float = 0.0
    energy_wh: float = 1000.0
    distance_m: float = 0.0


@dataclass(frozen=True)
class Goal:
    """A guidance goal: go to (and then hold) a point at a speed; ``None`` fields keep the present."""

    east_m: float
    north_m: float
    depth_m: float | None = None
    speed_mps: float | None = None
    hold: bool = True
    """Keep station at the point once there (else stop there)."""


class Vehicle:
    """One simulated vehicle: state, spec and the goal it is flying to."""

    def __init__(self, spec: VehicleSpec | None = None, state: VehicleState | None = None) -> None:
        self.spec = spec or VehicleSpec()
        self.state = state or VehicleState(energy_wh=self.spec.battery_wh)
        self.goal: Goal | None = None

    # -- guidance ---------------------------------------------------------------------------------
    def go_to(self, goal: Goal) -> None:
        self.goal = goal

    def stop(self) -> None:
        """No goal: the vehicle slows to a stop where it is."""
        self.goal = None

    @property
    def energy_left_pct(self) -> float:
        return 100.0 * self.state.energy_wh / self.spec.battery_wh

    @property
    def depleted(self) -> bool:
        return self.state.energy_wh <= 0.0

    def distance_to(self, east_m: float, north_m: float) -> float:
        return math.hypot(east_m - self.state.east_m, north_m - self.state.north_m)

    @property
    def arrived(self) -> bool:
        goal = self.goal
        if goal is None:
            return False
        close = self.distance_to(goal.east_m, goal.north_m) <= self.spec.arrival_radius_m
        level = goal.depth_m is None or abs(goal.depth_m - self.state.depth_m) <= 0.5
        return close and level

    # -- dynamics ---------------------------------------------------------------------------------
    def step(self, dt_s: float) -> VehicleState:
        """Advance by ``dt_s`` seconds (split into steps of at most 1 s for the turn limit)."""
        if not math.isfinite(dt_s) or dt_s < 0:
            raise ConfigError(f"dt_s: {dt_s!r} is not a duration")
        remaining = dt_s
        while remaining > 1e-12:
            step = min(1.0, remaining)
            self._step(step)
            remaining -= step
        return self.state

    def _step(self, dt: float) -> None:
        spec, state, goal = self.spec, self.state, self.goal
        heading = state.heading_deg
        depth = state.depth_m
        target_speed = 0.0
        if goal is not None and not self.depleted:
            distance = self.distance_to(goal.east_m, goal.north_m)
            wanted = goal.speed_mps if goal.speed_mps is not None else spec.cruise_speed_mps
            wanted = min(max(wanted, 0.0), spec.max_speed_mps)
            if distance > spec.arrival_radius_m:
                bearing = (
                    math.degrees(
                        math.atan2(goal.east_m - state.east_m, goal.north_m - state.north_m)
                    )
                    % 360.0
                )
                turn = (bearing - heading + 180.0) % 360.0 - 180.0
                limit = spec.max_turn_rate_dps * dt
                heading = (heading + max(-limit, min(limit, turn))) % 360.0
                # slow down for the last metres so as not to overshoot, and while turning hard
                target_speed = min(wanted, max(0.2, distance / 5.0))
                if abs(turn) > 60.0:
                    target_speed = min(target_speed, 0.5)
            if goal.depth_m is not None:
                change = goal.depth_m - depth
                limit = spec.max_depth_rate_mps * dt
                depth = max(0.0, depth + max(-limit, min(limit, change)))
        ramp = spec.acceleration_mps2 * dt
        speed = state.speed_mps + max(-ramp, min(ramp, target_speed - state.speed_mps))
        rad = math.radians(heading)
        east_step = (speed * math.sin(rad) + spec.current_east_mps) * dt
        north_step = (speed * math.cos(rad) + spec.current_north_mps) * dt
        energy = max(0.0, state.energy_wh - spec.power_w(speed) * dt / 3600.0)
        self.state = replace(
            state,
            time_s=state.time_s + dt,
            east_m=state.east_m + east_step,
            north_m=state.north_m + north_step,
            depth_m=depth,
            heading_deg=heading,
            speed_mps=speed,
            energy_wh=energy,
            distance_m=state.distance_m + math.hypot(east_step, north_step),
        )
