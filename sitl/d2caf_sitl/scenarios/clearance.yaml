# A clearance mission: the operator gives the squad one task, "clear this area", and the squad
# does the rest. The clearance decomposes into one survey box per survey vehicle, with whole lanes
# in proportion to their cruise speeds (7 lanes for the 2.0 m/s vehicle, 5 for the 1.5 m/s one,
# so that both finish at about the same time); each contact's reacquire, identify and neutralize
# join the clearance as its children (d2caf_sitl.clearance, docs/decomposition-and-waterspace.md).
# The vehicles are the default scenario's, with a second survey vehicle, and the MAVLink and CAN
# reacquisition vehicles can neutralize (a neutralized mine leaves the world).
# Waterspace management is on (docs/waterspace.md): the survey vehicles work at 20 m, the
# reacquisition vehicles at 10 m (so that they may work over a box while it is swept), every
# vehicle reserves its task's water (at no byte: the squad derives it from the task's claim and
# its type's depth),
# and two no-go zones lie across the survey vehicles' transits (a cable at any depth, a wreck from
# 15 to 40 m, which the reacquisition vehicles pass over).
name: clearance
seed: 1
duration_s: 28800          # 8 h
mission: clearance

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

waterspace:
  enabled: true
  depth_by_role: {survey: 20, reacquire: 10}
  # the same depths by task type, known to every instance: a reservation in its type's band
  # costs no message at all
  depth_by_task_type: {survey: 20, reacquire: 10, identify: 10, neutralize: 10}
  no_go:
    - {name: cable, east_min_m: -20, north_min_m: -100, east_max_m: 20, north_max_m: -15}
    - {name: wreck, east_min_m: 2030, north_min_m: -40, east_max_m: 2070, north_max_m: -10, top_m: 15, bottom_m: 40}

channel:
  rate: 1
  loss: {base_loss: 0.02, range_50_m: 3000, width_m: 400}
  # one 10 s slot per node and status period (60 s): a node's Status and its task news share a
  # frame (at 5 s, half the slots carried a task message alone, each paying a frame's overhead)
  tdma: {slot_s: 10, order: [1, 2, 3, 4, 5, 6]}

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

  - name: survey-2
    node_id: 2
    role: survey
    capabilities: [survey]
    adapter: mavlink
    d2caf: onboard
    speed_mps: 1.5
    max_speed_mps: 2.0
    battery_wh: 6000
    hotel_w: 60
    propulsion_w: 120
    start: {east_m: 2050, north_m: -50}

  - name: reacq-mavlink
    node_id: 3
    role: reacquire
    capabilities: [reacquire, identify, neutralize]
    adapter: mavlink
    d2caf: onboard
    speed_mps: 1.5
    battery_wh: 1500
    start: {east_m: -50, north_m: 0}

  - name: reacq-can
    node_id: 4
    role: reacquire
    capabilities: [reacquire, identify, neutralize]
    adapter: can
    d2caf: onboard
    speed_mps: 1.8
    max_speed_mps: 2.5
    battery_wh: 2000
    start: {east_m: -50, north_m: 50}

  - name: reacq-ccl
    node_id: 5
    role: reacquire
    capabilities: [reacquire]
    adapter: ccl
    d2caf: detached
    via: gateway-1
    speed_mps: 1.5
    battery_wh: 1000
    start: {east_m: 2050, north_m: 0}

  - name: gateway-1
    node_id: 6
    role: gateway
    capabilities: []
    adapter: onboard-d2caf
    d2caf: onboard
    speed_mps: 0
    start: {east_m: 1000, north_m: -100}
