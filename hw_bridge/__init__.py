"""Hardware side of the fleet's Backend protocol: OptiTrack NatNet client, command link, watchdog.

Not built yet; see the issue on the hardware bridge.
"""
