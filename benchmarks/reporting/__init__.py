"""Reports of benchmark suites, from run folders or from the data published beside a report.

* :mod:`~benchmarks.reporting.results_data`: a suite's runs as data (``curves.csv.gz``,
  ``manifest.json``): collected from run folders, published, read back, merged;
* :mod:`~benchmarks.reporting.significance`: Holm-adjusted Mann–Whitney tests per verdict family;
* :mod:`~benchmarks.reporting.ablations`: the fair trial's "do categories matter?" section;
* :mod:`~benchmarks.reporting.tuned_section`: a fair report's account of its tuning;
* :mod:`~benchmarks.reporting.plots`: learning curves and belief heatmaps;
* :mod:`~benchmarks.reporting.builder`: ``REPORT.md`` and ``runs.csv`` from all of the above.

The package is ``reporting`` rather than ``report`` because ``benchmarks/report.py`` is the CLI
(``python -m benchmarks.report``): a package of the same name would shadow it.
"""
