"""The pure control core: prediction model, MPC, terminal set, observer, baselines, tuning.

Nothing here does I/O, reads a clock or prints; everything takes its inputs as arguments and
returns values, so it can be tested and benchmarked on its own. Imports nothing from
``companion.link``, ``companion.flight`` or ``companion.evaluation``.
"""
