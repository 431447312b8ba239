# The soak scenario: a small, fast mission run many times with random faults
# (d2caf_sitl.soak). One survey vehicle, three reacquisition vehicles (MAVLink, CAN, and a
# REMUS-like one tasked through CCL by the gateway buoy) and the gateway, over 600 m x 500 m
# with 3 mines and a little clutter: the mission takes ~30 min without faults, the 2 h window
# leaves room for takeovers after faults.
name: soak
seed: 1
duration_s: 7200           # 2 h

area: {east_min_m: 0, north_min_m: 0, east_max_m: 600, north_max_m: 500}

mines: {count: 3}
clutter: {density_per_km2: 2}

survey_sonar:
  range_m: 100
  pd: 0.9
  pfa: 0.15
  position_error_m: 3
  min_range_m: 0
  false_alarm_per_km2: 0.5

reacquisition_sensor: {range_m: 10, dwell_s: 60, p_correct_class: 0.9}

channel:
  rate: 1
  loss: {base_loss: 0.02, range_50_m: 3000, width_m: 400}
  tdma: {slot_s: 5, order: [1, 2, 3, 4, 5]}

vehicles:
  - name: survey-1
    node_id: 1
    role: survey
    capabilities: [survey]
    adapter: mavlink
    d2caf: onboard
    speed_mps: 2.5
    max_speed_mps: 3.0
    battery_wh: 6000
    hotel_w: 60
    propulsion_w: 120
    start: {east_m: -50, north_m: -50}

  - name: reacq-mavlink
    node_id: 2
    role: reacquire
    capabilities: [reacquire, identify]
    adapter: mavlink
    d2caf: onboard
    speed_mps: 1.8
    max_speed_mps: 2.5
    battery_wh: 1000
    start: {east_m: -50, north_m: 0}

  - name: reacq-can
    node_id: 3
    role: reacquire
    capabilities: [reacquire, identify]
    adapter: can
    d2caf: onboard
    speed_mps: 1.8
    max_speed_mps: 2.5
    battery_wh: 1500
    start: {east_m: -50, north_m: 50}

  - name: reacq-ccl
    node_id: 4
    role: reacquire
    capabilities: [reacquire]
    adapter: ccl
    d2caf: detached
    via: gateway-1
    speed_mps: 1.5
    battery_wh: 1000
    start: {east_m: 650, north_m: 0}

  - name: gateway-1
    node_id: 5
    role: gateway
    capabilities: []
    adapter: onboard-d2caf
    d2caf: onboard
    speed_mps: 0
    start: {east_m: 300, north_m: -100}
