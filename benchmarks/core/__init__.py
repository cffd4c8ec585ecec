"""The bottom layer of ``benchmarks``: where the repository is, what a run ran on, statistics.

Nothing here imports a ``benchmarks`` module outside ``core``, ``cbd_wrappers`` or torch at import
time, so every other layer (and the speed benchmark's children, whose start-up is timed) can use it.
"""
