"""usv_runtime: the one rclpy node runtime shared by every node and host.

Base class, parameters, QoS profiles, lockstep inbox, spin, main.
"""
