# A larger squad for the speed benchmark and sweeps: 20 vehicles (3 survey, 17 reacquisition:
# MAVLink, CAN and four REMUS-like vehicles operated in detached mode through CCL from two
# gateway buoys) over a 4 km x 3 km area (12 km²) with 30 mines.
name: squad20
seed: 1
duration_s: 28800          # 8 h

area: {east_min_m: 0, north_min_m: 0, east_max_m: 4000, north_max_m: 3000}

mines: {count: 30}
clutter: {density_per_km2: 6}

survey_sonar: {range_m: 100, pd: 0.9, pfa: 0.15, position_error_m: 3, false_alarm_per_km2: 0.5}
reacquisition_sensor: {range_m: 10, dwell_s: 120, p_correct_class: 0.9}

channel:
  rate: 1
  loss: {base_loss: 0.02, range_50_m: 5000, width_m: 600}
  tdma: {slot_s: 4, order: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22]}

vehicles:
  - {name: survey-1, node_id: 1, role: survey, capabilities: [survey], adapter: mavlink,
     speed_mps: 2.0, max_speed_mps: 2.5, battery_wh: 6000, hotel_w: 60, propulsion_w: 120,
     start: {east_m: -50, north_m: -50}}
  - {name: survey-2, node_id: 2, role: survey, capabilities: [survey], adapter: mavlink,
     speed_mps: 2.0, max_speed_mps: 2.5, battery_wh: 6000, hotel_w: 60, propulsion_w: 120,
     start: {east_m: -70, north_m: -50}}
  - {name: survey-3, node_id: 3, role: survey, capabilities: [survey], adapter: mavlink,
     speed_mps: 2.0, max_speed_mps: 2.5, battery_wh: 6000, hotel_w: 60, propulsion_w: 120,
     start: {east_m: -90, north_m: -50}}
  - {name: reacq-mavlink-1, node_id: 4, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.5, battery_wh: 1500, start: {east_m: 0, north_m: -80}}
  - {name: reacq-can-2, node_id: 5, role: reacquire, capabilities: [reacquire, identify],
     adapter: can, speed_mps: 1.6, battery_wh: 1500, start: {east_m: 500, north_m: -80}}
  - {name: reacq-mavlink-3, node_id: 6, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.7, battery_wh: 1500, start: {east_m: 1000, north_m: -80}}
  - {name: reacq-can-4, node_id: 7, role: reacquire, capabilities: [reacquire, identify],
     adapter: can, speed_mps: 1.8, battery_wh: 1500, start: {east_m: 1500, north_m: -80}}
  - {name: reacq-mavlink-5, node_id: 8, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.5, battery_wh: 1500, start: {east_m: 2000, north_m: -80}}
  - {name: reacq-can-6, node_id: 9, role: reacquire, capabilities: [reacquire, identify],
     adapter: can, speed_mps: 1.6, battery_wh: 1500, start: {east_m: 2500, north_m: -80}}
  - {name: reacq-mavlink-7, node_id: 10, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.7, battery_wh: 1500, start: {east_m: 3000, north_m: -80}}
  - {name: reacq-can-8, node_id: 11, role: reacquire, capabilities: [reacquire, identify],
     adapter: can, speed_mps: 1.8, battery_wh: 1500, start: {east_m: 3500, north_m: -80}}
  - {name: reacq-mavlink-9, node_id: 12, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.5, battery_wh: 1500, start: {east_m: 0, north_m: -80}}
  - {name: reacq-can-10, node_id: 13, role: reacquire, capabilities: [reacquire, identify],
     adapter: can, speed_mps: 1.6, battery_wh: 1500, start: {east_m: 500, north_m: -80}}
  - {name: reacq-mavlink-11, node_id: 14, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.7, battery_wh: 1500, start: {east_m: 1000, north_m: -80}}
  - {name: reacq-can-12, node_id: 15, role: reacquire, capabilities: [reacquire, identify],
     adapter: can, speed_mps: 1.8, battery_wh: 1500, start: {east_m: 1500, north_m: -80}}
  - {name: reacq-mavlink-13, node_id: 16, role: reacquire, capabilities: [reacquire, identify],
     adapter: mavlink, speed_mps: 1.5, battery_wh: 1500, start: {east_m: 2000, north_m: -80}}
  - {name: reacq-ccl-1, node_id: 17, role: reacquire, capabilities: [reacquire], adapter: ccl,
     d2caf: detached, via: gateway-1, speed_mps: 1.5, battery_wh: 1000, start: {east_m: 4050, north_m: 0}}
  - {name: reacq-ccl-2, node_id: 18, role: reacquire, capabilities: [reacquire], adapter: ccl,
     d2caf: detached, via: gateway-1, speed_mps: 1.5, battery_wh: 1000, start: {east_m: 4050, north_m: 500}}
  - {name: reacq-ccl-3, node_id: 19, role: reacquire, capabilities: [reacquire], adapter: ccl,
     d2caf: detached, via: gateway-2, speed_mps: 1.5, battery_wh: 1000, start: {east_m: 4050, north_m: 1000}}
  - {name: reacq-ccl-4, node_id: 20, role: reacquire, capabilities: [reacquire], adapter: ccl,
     d2caf: detached, via: gateway-2, speed_mps: 1.5, battery_wh: 1000, start: {east_m: 4050, north_m: 1500}}
  - {name: gateway-1, node_id: 21, role: gateway, capabilities: [], adapter: onboard-d2caf, speed_mps: 0,
     start: {east_m: 2000, north_m: -100}}
  - {name: gateway-2, node_id: 22, role: gateway, capabilities: [], adapter: onboard-d2caf, speed_mps: 0,
     start: {east_m: 2000, north_m: 3100}}
