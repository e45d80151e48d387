"""Benchmarks: scripts that print figures (``dar-bench``, :mod:`.cli`).

:mod:`.cli` the ``dar-bench`` command and the core figures (controller,
offline and compiled loops, dar-tune, the ROS graph); :mod:`.graph` bare
rclpy rings and loops beside the graph; :mod:`.sessions` consecutive
realtime sessions judged as issue 13 asks; :mod:`.soak` long sessions
(memory, CPU per tick, stalls, losses); :mod:`.recorder` the recorder node
under 7 x 1 kHz; :mod:`.bridge` the myRIO bridge against the emulator;
:mod:`.writer` BagWriter alone. Nothing outside this package runs a bench.
"""
