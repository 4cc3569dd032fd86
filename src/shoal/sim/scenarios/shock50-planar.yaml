name: shock50-planar
description: >
  The kinematic simulation of shock propagation (paper section 5.1) in the plane: 50 agents
  settle into a compact disc at 3 m altitude, then are frozen; a message hop reaches
  neighbours within 5 m and takes one control step. An interferer approaches until the nearest
  agent is 6 m away (inside d_E1 = 8 m), hovers 3 s, and retreats until every agent is 15 m
  away: the alarm spreads, then the all-clear. The paper's swarm is a ball (scenario shock50);
  this is the planar variant.
seed: 0
duration: 30.0
dimensions: 2
params:
  # the paper's own protocol rules: a stored name is not forwarded, no heartbeat, no
  # expiry (docs/protocol.md, "Rule sets")
  protocol:
    rules: paper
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
