name: faults
description: >
  Faults during an escape: twelve agents flock at one altitude; one interferer flies through
  them at 90 % of their top speed. The first agent to detect it (agent 9, at 11.1 s) is lost
  mid-escape, while Active (it drops out of the world: its alarm is never cleared); then a 5 s
  radio blackout silences the whole swarm; all the while 10 % of the delivered copies are
  duplicated and 10 % reordered. With the robust protocol rules the lost detector's alarm
  expires (params.protocol.origin_expiry) and no agent stays Passive longer than that after
  the last genuine Active agent; compare --set params.protocol.rules=paper (docs/faults.md).
seed: 0
duration: 60.0
dimensions: 2
params:
  protocol:
    rules: robust
swarm:
  n: 12
  generator:
    kind: disc
    min_spacing: 2.5
    center: [0.0, 0.0, 3.0]
  vehicle:
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
controller:
  # the model measured best at keeping large swarms out of contact (docs/evasion-at-scale.md); the
  # paper's model: preset: paper
  preset: scale
  # neighbour velocity filter tuned for UVDAR's range errors (docs/calibration.md)
  estimator:
    process_noise: 0.5
  evasion: true
sensing:
  # UVDAR-like relative localisation of neighbours and interferer (docs/uvdar.md); the ideal
  # sensor: --set 'sensing.neighbors.uvdar=null' --set 'sensing.interferers.uvdar=null'
  neighbors:
    uvdar: {}
  interferers:
    range: 12.0
    uvdar: {}
interferers:
  - strategy: waypoints
    start: [-40.0, 1.0, 3.0]
    waypoints: [[40.0, 1.0, 3.0]]
    speed: 1.8
faults:
  - kind: agent_loss
    agents: [9]
    start: 17.0
    mode: remove
  - kind: radio_blackout
    start: 22.0
    stop: 27.0
  - kind: message_faults
    duplicate: 0.1
    reorder: 0.1
