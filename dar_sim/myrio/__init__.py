"""The emulated myRIO-1900: :mod:`.device` (the protocol's device end, a pure
state machine, docs/myrio_protocol.md), :mod:`.link` (ports and link
faults), :mod:`.emulator` (``dar-myrio-emulator``: the device, the link and
the simulated plant in one real-time loop)."""
