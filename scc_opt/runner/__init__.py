"""The experiment runner: an experiment TOML -> (row, seed) runs -> summary.

- :mod:`.experiment`: :class:`Experiment` and :func:`load_experiment` (the TOML file);
- :mod:`.runspec`: :class:`RunSpec`, what a worker is sent for one run;
- :mod:`.runs`: :func:`execute`, one run -> its numbers;
- :mod:`.executors`: where runs are computed (this process, worker processes, Dask);
- :mod:`.summary`: :func:`summarize`, the means, CIs and paired differences;
- :mod:`.session`: one ``scc-opt run`` with saved runs, ``--resume`` and progress;
- :mod:`.runstore`: the saved runs and their fingerprint;
- :mod:`.progress`: the progress line.
"""
