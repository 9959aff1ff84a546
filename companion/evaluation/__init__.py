"""Evaluation: metrics of a flight, reading logs, plots, the wind-case evaluation and its
report, and the controller bench.

The top of the library: may import ``control``, ``link`` and ``flight``; nothing below imports it.
"""
