"""The link to the vehicle: MAVSDK, the telemetry state feed, the watchdog, the clocks (wall,
vehicle, lockstep), and the bundled plant's process.

Imports only from ``companion.control`` below it, never from ``companion.flight`` or
``companion.evaluation``.
"""
