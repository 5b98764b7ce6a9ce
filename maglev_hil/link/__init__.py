"""What host and rig share about the wire, below both `transport/` and `rig/`.

`codec` (the one adapter over `firmware_protocol`'s API), `status` (a SensorFrame's status
bits and the rig's states, from `firmware_protocol`), `watchdog` (the watchdog for a frame
period), `stats` (link counters and the round-trip histogram) and `opening` (why a port or
bus did not open). It imports nothing from `transport/`, `rig/` or any layer above them, so
a serial or CAN backend loads no rig module and the rig process no host transport.
"""
