"""The world around the swarm: sensing (ideal, UVDAR, GNSS-like, obstacles), the radio, vehicle
models, interferers, static obstacles, faults, hostile transmitters and the neighbour search.

It holds the ground truth; the onboard software never imports it.
"""
