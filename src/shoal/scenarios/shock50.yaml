name: shock50
description: >
  The paper's kinematic simulation of shock propagation (section 5.1): 50 agents settle into a
  compact group with the ideal (kinematic) vehicle, then are frozen; a message hop reaches
  neighbours within 5 m and takes one control step. An interferer approaches until the
  nearest agents detect it, waits, and leaves: the alarm spreads, then the all-clear.
seed: 0
duration: 35.0
dimensions: 3
swarm:
  n: 50
  generator:
    kind: ball
    radius: 9.0
    min_spacing: 2.5
    center: [0.0, 0.0, 10.0]
  settle: 60.0
  frozen: true
  vehicle:
    model: ideal
    max_speed: 2.0
    max_acceleration: 2.0
radio:
  range: 5.0
  latency: 0.1
interferers:
  - strategy: waypoints
    frame: swarm
    start: [30.0, 0.0, 0.0]
    waypoints: [[14.0, 0.0, 0.0], [45.0, 0.0, 0.0]]
    pauses: [3.0, 0.0]
    speed: 1.8
