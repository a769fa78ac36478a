"""Outputs of an experiment: ``summary.json``, ``runs.csv``, ``report.md`` and figures.

- :mod:`.report`: the files of a results folder and the Markdown report;
- :mod:`.figures`: the PNG figures;
- :mod:`.fleet_report`: the fleet's report lines and figures.
"""
