name: shock50
description: >
  The paper's kinematic simulation of shock propagation (section 5.1): 50 agents settle into a
  compact group in the plane, then are frozen; a message hop reaches neighbours within 5 m
  and takes one control step. An interferer approaches until the nearest agent detects it,
  waits, and leaves: the alarm spreads, then the all-clear.
seed: 0
duration: 30.0
dimensions: 2
swarm:
  n: 50
  generator:
    kind: disc
    radius: 12.0
    min_spacing: 2.5
    center: [0.0, 0.0, 3.0]
  settle: 60.0
  frozen: true
  vehicle:
    # Settling needs dissipation: the ideal vehicle has none (the swarm keeps oscillating),
    # so the group settles with the damped tracker; once frozen the vehicle plays no role.
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
radio:
  range: 5.0
  latency: 0.1
interferers:
  - strategy: waypoints
    frame: swarm
    start: [30.0, 0.0, 0.0]
    waypoints: [[17.0, 0.0, 0.0], [45.0, 0.0, 0.0]]
    pauses: [3.0, 0.0]
    speed: 1.8
