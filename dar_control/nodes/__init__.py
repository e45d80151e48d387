"""ROS 2 nodes of dar_aifo (the only part of dar_control that imports rclpy).

Each node is a thin wrapper (declare parameters, wire topics, call the core,
publish) built from the shared pieces: :mod:`.topics` (topic names, QoS),
:mod:`.messages` (message builders, readers and validation), :mod:`.runtime`
(``run_node``: executor, signals, exit codes), :mod:`.shared` (the scenario and
time-mode parameters) and :mod:`.params` (parameter tables with descriptors,
ranges and refusal of bad runtime sets); :mod:`.common` keeps the old imports. This ``__init__`` imports nothing so that the
core stays importable without ROS.
"""
