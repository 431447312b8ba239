# A gateway buoy: the acoustic link to the squad below, an IP link to the shore above. Detached
# agents (an operational vehicle tasked through its own command link) will run here.
instance: {id: 50, name: gateway-buoy}
message_sets: [d2caf]
task_dictionary: mcm
world: {store: sqlite, path: state/gateway.sqlite}
streams:
  acoustic:
    transport: {kind: broker, endpoint: "tcp://127.0.0.1:5570", position: [500, -200, 1]}
    frame: {frame_bytes: 32, tag_bits: 32, auth_key_env: D2CAF_ACOUSTIC_KEY}
    queues:
      d2caf.Status: {priority: 1, ttl_s: 120, max_queued: 1}
      d2caf.Task: {priority: 4, ttl_s: 1800, ack: true}
    min_frame_interval_s: 3.2
  shore:
    transport: {kind: zmq, bind: "tcp://127.0.0.1:5601", peers: ["tcp://127.0.0.1:5602"]}
    frame: {frame_bytes: 1024, tag_bits: 128, counter_bits: 16, crc: crc-32, replay_window: 1024, auth_key_env: D2CAF_SHORE_KEY}
