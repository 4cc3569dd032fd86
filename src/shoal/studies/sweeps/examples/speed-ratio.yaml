name: speed-ratio
description: >
  How often does the 3-UAV swarm of the paper's Gazebo case get caught, with and without
  evasion, as the interferer gets faster? A pursuing interferer from a random direction,
  the UVDAR sensor model of the scenario and 20 % message loss; 200 seeds per point.
scenario: evasion
set:
  - 'interferers.0={"strategy": "pursue_nearest", "frame": "swarm", "start": [-40.0, 0.0, 0.0], "speed_ratio": 0.9, "stop_time": 45.0}'
  - radio.drop_probability=0.2
vary:
  - path: interferers.0.speed_ratio
    grid: {low: 0.5, high: 1.0, num: 6}
  - path: controller             # the whole section: keep the scenario's filter tuning
    values:
      - {evasion: true, estimator: {process_noise: 0.5}}
      - {evasion: false, interferer_as_obstacle: true, estimator: {process_noise: 0.5}}
  - path: interferers.0.start
    direction: {radius: 40.0, center: [0.0, 0.0, 0.0]}
    per: run
seeds: 200
