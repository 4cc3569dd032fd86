"""The simulation: the step loop over R >= 1 replicas, the decide-phase engines, the step record
and run folders, the metrics, the scenario schema and its built-in scenarios.
"""
