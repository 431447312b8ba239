# The d2caf message set: what instances say to each other over links of tens of bytes a minute.
# Positions are east/north metres from the squad's datum (set in the instance configuration),
# times are UTC seconds of the day; receivers place them with their own clock.
set: d2caf
description: Squad coordination messages of d2caf (status, tasks, task updates, synchronisation, anti-entropy digests).
header: prefix
messages:
  - name: TaskId
    description: A task's identity, unique in the squad - the creating instance and its sequence number.
    fields:
      - {name: creator, kind: uint, max: 63, description: id of the instance that created the task}
      - {name: sequence, kind: uint, max: 1023, description: the creator's task counter (wraps)}

  - name: Status
    id: 1
    max_bytes: 16
    description: Where a vehicle is, what it is doing and what it can do.
    fields:
      - {name: sender, kind: uint, max: 63}
      - {name: time_of_day_s, kind: real, min: 0, max: 86396, resolution: 4}
      - {name: east_m, kind: real, min: -32768, max: 32766, resolution: 2}
      - {name: north_m, kind: real, min: -32768, max: 32766, resolution: 2}
      - {name: depth_m, kind: real, min: 0, max: 1000, resolution: 0.5}
      - {name: heading_deg, kind: real, min: 0, max: 360 - 360/256, resolution: 360/256}
      - {name: speed_mps, kind: real, min: 0, max: 6.3, resolution: 0.1, clamp: true}
      - {name: energy_pct, kind: uint, max: 100, description: "energy left, percent of full"}
      - name: current_task
        kind: message
        optional: true
        fields:
          - {name: task_id, kind: message, message: TaskId}
          - {name: progress_pct, kind: real, min: 0, max: 100, resolution: 4}
      - {name: capability_bits, kind: uint, max: 255, description: one bit per task type it can do now}
      - {name: squad_size, kind: uint, min: 1, max: 64, description: members the sender believes the squad has}

  - name: Task
    id: 2
    max_bytes: 17
    description: A task for the squad - created by a vehicle (a contact to reacquire) or an operator.
    # 17 bytes (was 14): the optional parent costs every task its presence bit, and a child of a
    # task tree 16 bits more (a survey box of a clearance, with its area and parameter: 129 bits).
    # A Task goes out once per task (and twice again), a handful an hour: the link hardly feels it.
    fields:
      - {name: task_id, kind: message, message: TaskId}
      - name: task_type
        kind: enum
        bits: 4
        open: true
        values: [survey, reacquire, identify, neutralize]
        description: type from the task dictionary (MCM names; other dictionaries use the codes)
      - {name: east_m, kind: real, min: -32768, max: 32766, resolution: 2}
      - {name: north_m, kind: real, min: -32768, max: 32766, resolution: 2}
      - name: area
        kind: message
        optional: true
        description: a rectangle centred on the position (survey tasks)
        fields:
          - {name: width_m, kind: real, min: 0, max: 4092, resolution: 4}
          - {name: length_m, kind: real, min: 0, max: 4092, resolution: 4}
          - {name: orientation_deg, kind: real, min: 0, max: 180 - 360/256, resolution: 360/256}
      - {name: priority, kind: uint, max: 7}
      - {name: created_time_of_day_s, kind: real, min: 0, max: 86396, resolution: 4}
      - {name: parameter, kind: uint, max: 1023, optional: true, description: one type parameter (e.g. survey lane spacing in metres)}
      - {name: parent, kind: message, message: TaskId, optional: true, description: "the parent of a child in a task tree (a survey box of a clearance, a contact's follow-up in its area)"}

  - name: TaskUpdate
    id: 3
    max_bytes: 6
    description: A change of a task's state, announced by the vehicle that made it.
    fields:
      - {name: task_id, kind: message, message: TaskId}
      - name: state
        kind: enum
        values: [open, claimed, active, done, failed, abandoned, cancelled, reopened]
      - {name: vehicle, kind: uint, max: 63}
      - {name: progress_pct, kind: real, min: 0, max: 100, resolution: 4}
      - {name: remaining_s, kind: real, min: 0, max: 15300, resolution: 60, optional: true, clamp: true, description: expected time to finish}
      - {name: epoch, kind: uint, max: 15, description: "how many times the task was reopened (mod 16): orders updates so that merging them commutes"}

  - name: Sync
    id: 4
    max_bytes: 6
    description: Ad hoc coalition forming - who I am, what I can do, how big I think the squad is.
    fields:
      - {name: sender, kind: uint, max: 63}
      - {name: capability_bits, kind: uint, max: 255}
      - {name: squad_size, kind: uint, min: 1, max: 64}
      - {name: synchronising, kind: bool, description: the sender is in the synchronisation state}

  - name: Digest
    id: 5
    max_bytes: 3
    description: "Anti-entropy - what the sender knows of the squad's tasks, in a few bits: a peer whose own differs pushes what it knows (d2caf.anti_entropy)."
    fields:
      - {name: salt, kind: uint, max: 7, description: "chooses the buckets and the hash (a new salt each digest: no two task tables look alike for ever)"}
      - name: buckets
        kind: array
        length: 8
        items: {kind: uint, max: 3}
        description: "per bucket of task ids, a 2-bit hash of the outcome, or known-and-live state, of each task in it"

  - name: CbbaBid
    description: "One CBBA bid: a task and when the bidder would be done with it (d2caf.allocation.cbba)."
    fields:
      - {name: task_id, kind: message, message: TaskId}
      - {name: done_tick, kind: uint, max: 2047, description: "when the bidder would be done with the task, in 8 s ticks of the squad's clock modulo 2048 (a window of about 4.5 h around the receiver's now)"}

  - name: CbbaBundle
    id: 6
    max_bytes: 11
    description: "CBBA - the sender's bundle: the tasks it wins, in the order it added them, each with its bid (d2caf.allocation.cbba). A task it no longer lists, it no longer wins."
    fields:
      - name: bids
        kind: array
        max_items: 3
        items: {kind: message, message: CbbaBid}

  - name: CbbaWinners
    id: 7
    max_bytes: 11
    description: "CBBA - what the sender believes of other members' winning bids, relayed to a member whose bundle contradicts them (d2caf.allocation.cbba)."
    fields:
      - name: winners
        kind: array
        max_items: 2
        items:
          kind: message
          fields:
            - {name: bid, kind: message, message: CbbaBid}
            - {name: winner, kind: uint, max: 63, description: "the winning member (0: none)"}
            - {name: age_s, kind: real, min: 0, max: 450, resolution: 30, clamp: true, description: "how old the sender's news of the winner is"}

  - name: Reservation
    id: 8
    max_bytes: 12
    description: "Waterspace management - what cannot be derived of the waterspace a vehicle holds for its task: its depth band, and its box when the task's plan does not give it (d2caf.waterspace, d2caf.waterspace_implicit)."
    # 7 bytes without the box (51 bits with the header), 12 with it (93 bits). Most reservations
    # send nothing: a peer derives them from the task's claim and definition and the vehicle's
    # band said before (docs/waterspace.md, "Implicit reservations").
    fields:
      - {name: vehicle, kind: uint, max: 63, description: the vehicle that holds the waterspace}
      - {name: task_id, kind: message, message: TaskId}
      - name: box
        kind: message
        optional: true
        description: "the box, when it is not the one its task's plan implies"
        fields:
          - {name: east_m, kind: real, min: -32768, max: 32760, resolution: 8, description: centre of the box}
          - {name: north_m, kind: real, min: -32768, max: 32760, resolution: 8}
          - {name: half_east_m, kind: real, min: 0, max: 2040, resolution: 8, clamp: true, description: half the box's east-west side}
          - {name: half_north_m, kind: real, min: 0, max: 2040, resolution: 8, clamp: true, description: half the box's north-south side}
      - {name: top_m, kind: real, min: 0, max: 254, resolution: 2, clamp: true, description: top of the depth band}
      - {name: thickness_m, kind: real, min: 0, max: 62, resolution: 2, clamp: true, description: the depth band's thickness}
      - {name: ends_in_s, kind: real, min: 0, max: 15300, resolution: 60, clamp: true, description: "expected end of the window, from the time it is heard"}
      - {name: priority, kind: uint, max: 7, description: the task's priority (the yield rule's first key)}
