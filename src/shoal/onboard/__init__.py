"""The onboard software: what flies on each UAV (the controller, forces, modes and protocol, the
velocity filter, the implicit channel's rules, the shared interferer position, the paper's
equations and parameters, and the batch engine that runs every agent's controller in one
compiled step).

It imports nothing from the world, the simulation or the tools: only ``shoal.boundary``,
``shoal.config``, ``shoal.inputs`` and ``shoal.jit``.
"""
