"""usv_core: pure core of usv-formation (no rclpy).

Protocol names, QoS as data, exit codes, scenario schema/loading/validation, parameter codec,
run record, atomic writes.
"""
