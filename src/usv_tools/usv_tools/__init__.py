"""usv_tools: everything above the nodes.

Orchestration (usvf run, hosts), recorder, rosbag2 MCAP I/O, replay, analysis, metrics, figures,
report, compare, export, ablation and the usvf CLI.
"""
