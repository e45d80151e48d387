"""ROS 2 nodes of dar_aifo (the only part of dar_control that imports rclpy).

Each node is a thin wrapper (declare parameters, wire topics, call the core,
publish) built from the shared pieces in :mod:`dar_control.nodes.common`
(topic names, QoS, message conversion and validation, ``run_node``) and
:mod:`dar_control.nodes.params` (parameter tables with descriptors, ranges and
refusal of bad runtime sets). This ``__init__`` imports nothing so that the
core stays importable without ROS.
"""
