name: forest
description: >
  A swarm escaping an interferer through a field of poles. Ten UAVs flock at one altitude in a
  clearing of a 60 m x 40 m forest (80 poles of 0.15 to 0.3 m radius, at least 4 m apart);
  one interferer pursues the nearest agent from 30 m beyond the swarm's -x side at
  90 % of the swarm's top speed, steering around the poles. Evasion on, neighbours and
  interferer localised with UVDAR as in `evasion`; each agent senses the closest point of
  every pole within 6 m and slides around it (the static-obstacle term's slide mode,
  docs/world.md). The `scale` model preset (the paper's model: --set controller.preset=paper).
seed: 0
duration: 60.0
dimensions: 2
params:
  protocol:
    rules: paper
swarm:
  n: 10
  generator:
    kind: disc
    radius: 5.0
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
  estimator:
    process_noise: 0.5
  evasion: true
  # slide around the poles with a short set, acting earlier the faster an agent approaches
  # (docs/world.md: the repel set of the default stalls the escape at the gaps)
  static_obstacles_mode: slide
  static_obstacles_braking: 1.0
  static_obstacles: {d_max: 0.5, d_s: 0.25, k1: 15.0, k2: 110.227}
sensing:
  neighbors:
    uvdar: {}
  interferers:
    range: 12.0
    uvdar: {}
  obstacles:
    range: 6.0
    inside: out
world:
  interferers_avoid: true
  forest:
    region: [-20.0, -20.0, 40.0, 20.0]
    count: 80
    radius: [0.15, 0.3]
    min_gap: 4.0
    clear:
      - center: [0.0, 0.0]
        radius: 6.0
interferers:
  - strategy: pursue_nearest
    frame: swarm
    start: [-1.0, 0.0, 0.0]
    outside: 30.0
    speed_ratio: 0.9
