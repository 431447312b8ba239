# A small squad for the process tests (d2caf squad, tests/integration/test_squad_processes.py):
# two MAVLink reacquisition vehicles with d2caf onboard and a gateway buoy, over a small area
# with no survey vehicle and no objects: the operator's tasks come from the test (tasks.inject at
# the topside). With the topside the launcher starts 4 instances, 2 stubs, the broker and the
# world process.
name: small-processes
seed: 3
duration_s: 3600

area: {east_min_m: 0, north_min_m: 0, east_max_m: 400, north_max_m: 300}
objects: []

reacquisition_sensor: {range_m: 10, dwell_s: 60, p_correct_class: 0.9}

channel:
  rate: 1
  loss: {base_loss: 0.02, range_50_m: 3000, width_m: 400}
  tdma: {slot_s: 4, order: [1, 2, 3]}

vehicles:
  - name: reacq-a
    node_id: 1
    role: reacquire
    capabilities: [reacquire, identify]
    adapter: mavlink
    speed_mps: 2.0
    start: {east_m: 0, north_m: 0}

  - name: reacq-b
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
    start: {east_m: 200, north_m: -50}
