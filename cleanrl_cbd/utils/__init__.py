"""Plumbing the three scripts share that changes no number a run produces.

* :mod:`~cleanrl_cbd.utils.cli`: parsing, the checks made before anything is written, one-line
  errors, ``--resume`` with the stored flags, missing optional packages;
* :mod:`~cleanrl_cbd.utils.renamed`: flags renamed across releases (old names still parse);
* :mod:`~cleanrl_cbd.utils.models`: ``model.pt`` files for ``--eval-only``;
* :mod:`~cleanrl_cbd.utils.progress`: the progress bar or plain progress lines, the summary line.
"""
