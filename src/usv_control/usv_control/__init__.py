"""usv_control: adaptive RBF-NN sliding-mode controller with uniform input quantizer (pure, no rclpy).

Modules: :mod:`usv_control.quantizer` (Q1), :mod:`usv_control.rbf` (C3), :mod:`usv_control.smc`
(C1)-(C5). Parameters come from ROS 2 parameters (nodes) or from ``usv_sim.fleet`` (scenarios).
"""
