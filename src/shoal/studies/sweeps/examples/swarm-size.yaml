name: swarm-size
description: >
  How does the closest approach of a pursuing interferer, and the swarm's own spacing, change
  as the flock grows from 10 to 1,000 agents (open-flock, evasion on)?
scenario: open-flock
set:
  - duration=60
  - record.every=10
vary:
  - path: swarm.n
    values: [10, 30, 100, 300, 1000]
seeds: 5
