"""Hardware side of dar_aifo: the myRIO-1900 serial protocol and its bridge.

``protocol`` is the pure codec (no serial port, no ROS); see
``docs/myrio_protocol.md`` for the wire format. Importing this package
imports nothing else, so ROS-free code can use the codec.
"""
