"""The flight: missions and QGroundControl plans, the app config, the stage machine, the loop
that runs it (`runner.fly`), the flight log and the dashboard.

Imports from ``companion.control`` and ``companion.link`` below it, never from
``companion.evaluation``.
"""
