"""``escort-paper``: the paper's experiments, run through escort-eval's evaluation path and
cached per point, analysed into claims beside the paper's numbers (docs/results.md).

Modules: ``cli`` (the command), ``registry`` (the experiments, in paper order), ``exp_*`` (one
family of experiments each), ``points`` / ``maps`` (the cached tasks), ``runner`` (plan, check,
run, analyse), ``models`` (which policy files, checked how), ``stats`` / ``rows`` (intervals,
verdicts), ``loss_gain`` / ``value_map`` (the two analyses that need more than a summary),
``figures``, ``report`` (docs/results.md), ``training`` (``--train``).
"""
