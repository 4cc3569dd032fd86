name: shock50
description: >
  The paper's kinematic simulation of shock propagation (section 5.1): 50 agents settle into a
  compact ball in 3-D ("a shape similar to a sphere"), then are frozen; a message hop reaches
  neighbours within 5 m and takes one control step. An interferer approaches until the nearest
  agent is 6 m away (inside d_E1 = 8 m, so it is detected), hovers 3 s, and retreats until
  every agent is 15 m away (beyond d_E2 = 10 m): the alarm spreads, then the all-clear. The
  approach is set by distances to the swarm, so it works for any seed and any N.
seed: 0
duration: 30.0
dimensions: 3
params:
  # the paper's own protocol rules: a stored name is not forwarded, no heartbeat, no
  # expiry (docs/protocol.md, "Rule sets")
  protocol:
    rules: paper
swarm:
  n: 50
  generator:
    kind: ball
    min_spacing: 2.5
    # No radius: the ball is sized to the spacing for any n. The centre is high enough that
    # the settled ball stays above the ground for every seed (its lowest agent ends up to
    # about 7 m below the centre: docs/calibration.md).
    center: [0.0, 0.0, 10.0]
  settle: 60.0
  frozen: true
  vehicle:
    # Settling needs dissipation: the ideal vehicle has none (the swarm keeps oscillating),
    # so the group settles with the damped tracker; once frozen the vehicle plays no role.
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
controller:
  # the paper's model (controller.preset: paper), pinned: the mean over the neighbours, no
  # acceleration budget, no braking (docs/evasion-at-scale.md: the options beside it)
  preset: paper
  separation_aggregation: mean
  separation_priority: null
radio:
  range: 5.0
  latency: 0.1
interferers:
  - strategy: approach
    frame: swarm
    start: [1.0, 0.0, 0.0]
    outside: 12.0
    speed: 1.8
    stop_distance: 6.0
    hold: 3.0
    leave_distance: 15.0
