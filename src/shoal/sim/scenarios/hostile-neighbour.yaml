name: hostile-neighbour
description: >
  Twelve agents flocking in the plane, chased for 40 s by an interferer that pursues the
  nearest agent, while three hostile transmitters flying in the middle of the swarm attack the alarm
  protocol: one forges far-future alarms in the name of agent 0, one floods alarms from many
  origins, one replays what it overheard 5 s earlier. With the protocol's protections no agent
  stays Passive much longer than the expiry after the last genuine alarm; with signed links
  (--set radio.signing_key=...) the forgeries and replays are dropped at reception.
seed: 0
duration: 80.0
dimensions: 2
swarm:
  n: 12
  generator:
    kind: disc
    min_spacing: 2.5
    center: [0.0, 0.0, 3.0]
controller:
  # the model measured best at keeping large swarms out of contact (docs/evasion-at-scale.md); the
  # paper's model: preset: paper
  preset: scale
  # neighbour velocity filter tuned for UVDAR's range errors (docs/calibration.md)
  estimator:
    process_noise: 0.5
sensing:
  # UVDAR-like relative localisation of neighbours and interferer (docs/uvdar.md); the ideal
  # sensor: --set 'sensing.neighbors.uvdar=null' --set 'sensing.interferers.uvdar=null'
  neighbors:
    uvdar: {}
  interferers:
    range: 12.0
    uvdar: {}
radio:
  latency: 0.2
interferers:
  - strategy: pursue_nearest
    frame: swarm
    start: [-30.0, 0.0, 0.0]
    speed_ratio: 0.9
    start_time: 5.0
    stop_time: 40.0
hostile:
  - attack: forge
    frame: follow
    position: [0.0, 0.0, 0.0]
    origin: 0
    timestamp: future
    offset: 1.0e9
    period: 2.0
    start_time: 2.0
  - attack: flood
    frame: follow
    position: [1.0, 1.0, 0.0]
    origins: 12
    start_time: 50.0
    stop_time: 52.0
  - attack: replay
    frame: follow
    position: [-1.0, 0.0, 0.0]
    delay: 5.0
