"""The bottom layer of ``benchmarks``: where the repository is and what a run ran on.

Nothing here imports another ``benchmarks`` module, ``cbd_wrappers`` or torch at import time, so
every other layer (and the speed benchmark's children, whose start-up is timed) can use it.
"""
