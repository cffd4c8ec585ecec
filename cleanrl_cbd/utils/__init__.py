"""Plumbing the three scripts share that changes no number a run produces (what does lives in
the scripts, or in ``cbd_wrappers`` when it is CBD maths).

* :mod:`~cleanrl_cbd.utils.cli`: the shared flags, parsing, the checks made before anything is
  written, one-line errors, ``--resume`` with the stored flags, the store built from its flags,
  missing optional packages;
* :mod:`~cleanrl_cbd.utils.checks`: each script's checks of its flags, env and model file;
* :mod:`~cleanrl_cbd.utils.renamed`: flags renamed across releases (old names still parse);
* :mod:`~cleanrl_cbd.utils.runlog`: the run folder, written and read: ``config.json``,
  ``metrics.jsonl`` (and TensorBoard, wandb), ``DONE``, the key names, what ``main()`` returns;
* :mod:`~cleanrl_cbd.utils.episodes`: one record per finished episode; the evaluation loop;
* :mod:`~cleanrl_cbd.utils.buffers`: replay buffers;
* :mod:`~cleanrl_cbd.utils.perf`: acting on one torch thread; timed sections;
* :mod:`~cleanrl_cbd.utils.checkpoint`: ``--checkpoint-every`` and ``--resume``;
* :mod:`~cleanrl_cbd.utils.models`: ``model.pt`` files, written and read for ``--eval-only``;
* :mod:`~cleanrl_cbd.utils.progress`: the progress bar or plain progress lines, the summary line.
"""
