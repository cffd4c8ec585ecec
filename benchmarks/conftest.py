"""pytest's settings for ``pytest --doctest-modules benchmarks``.

``results/`` holds measurement records, not modules: each script there ran against the commit its
report names and imports what that commit had, so it is not collected.
"""

collect_ignore_glob = ["results/*"]
