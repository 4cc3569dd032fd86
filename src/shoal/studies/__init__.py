"""Studies of many runs: sweeps and optimisation, the paper reproduction report and its published
claims.
"""
