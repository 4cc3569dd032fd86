name: enlarged-detection
description: >
  Baseline of the paper's section 5.3: evasion off, the interferer detected at twice the
  range (24 m) and repelled by a strengthened separation set, as for a static obstacle in
  Petracek et al. (separation acts up to 5.5 m instead of 3.5 m, steep branch below 4 m).
seed: 0
duration: 60.0
dimensions: 2
swarm:
  positions:
    - [0.0, 0.0, 3.0]
    - [3.0, 0.0, 3.0]
    - [1.5, 2.6, 3.0]
  vehicle:
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
controller:
  evasion: false
  interferer_as_obstacle: true
  obstacle_separation:
    d_max: 4.5
    d_s: 3.0
    k1: 15.0
    k2: 467.654
sensing:
  interferers:
    range: 24.0
interferers:
  - strategy: waypoints
    start: [-40.0, 1.0, 3.0]
    waypoints: [[12.0, 1.0, 3.0]]
    speed: 1.8
