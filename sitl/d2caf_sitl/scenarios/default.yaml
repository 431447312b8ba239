# The default SITL scenario: one survey vehicle, three reacquisition vehicles (one MAVLink, one
# CAN, one REMUS-like operated in detached mode through CCL from the gateway buoy), and the
# gateway buoy, over a 2 km x 1.5 km area (3 km²) with 10 mines and some clutter.
# Navigation is perfect here (nav_drift_pct 0, the default). Give a vehicle e.g. nav_drift_pct: 0.3
# to make it dead-reckon (RMS error 0.3 % of the distance run since its last surface GPS fix): it
# then reaches where it believes a contact is, the sensor looks from where it really is, and some
# contacts are missed.
name: default
seed: 1
duration_s: 21600          # 6 h

area: {east_min_m: 0, north_min_m: 0, east_max_m: 2000, north_max_m: 1500}

mines: {count: 10}
clutter: {density_per_km2: 8}

survey_sonar:
  range_m: 100
  pd: 0.9
  pfa: 0.15
  position_error_m: 3
  min_range_m: 0
  false_alarm_per_km2: 0.5

reacquisition_sensor: {range_m: 10, dwell_s: 120, p_correct_class: 0.9}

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
    speed_mps: 2.0
    max_speed_mps: 2.5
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
    speed_mps: 1.5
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
    start: {east_m: 2050, north_m: 0}

  - name: gateway-1
    node_id: 5
    role: gateway
    capabilities: []
    adapter: onboard-d2caf
    d2caf: onboard
    speed_mps: 0
    start: {east_m: 1000, north_m: -100}
