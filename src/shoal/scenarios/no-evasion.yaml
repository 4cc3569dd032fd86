name: no-evasion
description: >
  Baseline of the paper's section 5.2: the same three UAVs and interferer, evasion off; each
  UAV treats a detected interferer as a static obstacle in its Separation force, with the
  separation parameters it uses for its neighbours.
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
sensing:
  interferers:
    range: 12.0
interferers:
  - strategy: waypoints
    start: [-40.0, 1.0, 3.0]
    waypoints: [[12.0, 1.0, 3.0]]
    speed: 1.8
