"""The paper's stability metrics (README.md, "Metrics"): jerk per IMU, vibration cost, Table I comparisons.

A package of its own so that the simulator, the field-log tools and the benchmark all share one
definition without depending on each other.
"""
