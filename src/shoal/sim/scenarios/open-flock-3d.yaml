name: open-flock-3d
description: >
  A 3-D flock of 20 agents above the ground (ground plane at z = 0, world.ground), starting
  settled: hovering on a cubic lattice at 3.4 m, next to the pair equilibrium l + d_min =
  3.5 m (the random ball start of earlier versions: generator.kind=ball). One interferer
  pursues the nearest agent in 3-D (level: false) at 90 % of the swarm's top speed. It starts
  30 m beyond the farthest agent, above the swarm on its -x side, so it dives at the swarm and
  the agents escape downwards and sideways; the ground holds them (no agent below z =
  body_radius). Evasion on, with the `scale` model preset and UVDAR-like sensing (the
  paper's model: --set controller.preset=paper).
seed: 0
duration: 40.0
dimensions: 3
world:
  ground: 0.0
swarm:
  n: 20
  generator:
    kind: lattice
    spacing: 3.4
    # The 20 lattice points nearest the centre reach about 4.8 m from it; the centre is high
    # enough that the lattice starts above the ground.
    center: [0.0, 0.0, 11.0]
  vehicle:
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
controller:
  # the model measured best at keeping large swarms out of contact (docs/evasion-at-scale.md); the
  # paper's model: preset: paper
  preset: scale
  # in 3-D the UVDAR-like velocity estimates are noisier: with the preset's 1 m/s deadband
  # the braking term pushes the settled lattice apart (3 groups within 40 s without an
  # interferer); 1.5 m/s keeps it one group (docs/evasion-at-scale.md)
  separation_braking_deadband: 1.5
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
interferers:
  - strategy: pursue_nearest
    frame: swarm
    start: [-1.0, 0.0, 1.0]
    outside: 30.0
    speed_ratio: 0.9
    level: false
