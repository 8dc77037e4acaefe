"""The paper's stability metrics (DESIGN §3): jerk per IMU, vibration cost, Table I comparisons.

A package of its own so that the simulator, the field-log tools and the benchmark all share one
definition without depending on each other.
"""
