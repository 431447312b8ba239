# A whole MCM mission small enough for the process tests (d2caf squad in CI,
# tests/integration/test_squad_processes.py): a MAVLink survey vehicle, a MAVLink reacquisition
# vehicle and a gateway buoy over 300 m x 200 m with two mines. The survey finds the contacts,
# the reacquisition vehicle classifies them, mine-like ones become identify tasks; ~20 min of
# mission time. With the topside: 4 instances, 2 stubs, the broker and the world process.
name: small-mission
seed: 2
duration_s: 3600

area: {east_min_m: 0, north_min_m: 0, east_max_m: 300, north_max_m: 200}

objects:
  - {id: 1, east_m: 80, north_m: 60, kind: mine}
  - {id: 2, east_m: 220, north_m: 140, kind: mine}

survey_sonar: {range_m: 100, pd: 1.0, pfa: 0.0, position_error_m: 2, min_range_m: 0}
reacquisition_sensor: {range_m: 10, dwell_s: 60, p_correct_class: 1.0}

channel:
  rate: 1
  loss: {base_loss: 0.02, range_50_m: 3000, width_m: 400}
  tdma: {slot_s: 4, order: [1, 2, 3]}

vehicles:
  - name: survey-1
    node_id: 1
    role: survey
    capabilities: [survey]
    adapter: mavlink
    speed_mps: 2.5
    start: {east_m: 0, north_m: 0}

  - name: reacq-1
    node_id: 2
    role: reacquire
    capabilities: [reacquire, identify]
    adapter: mavlink
    speed_mps: 2.0
    start: {east_m: 0, north_m: 100}

  - name: gateway-1
    node_id: 3
    role: gateway
    adapter: onboard-d2caf
    speed_mps: 0
    start: {east_m: 150, north_m: -50}
