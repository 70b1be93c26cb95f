"""The study of TRPO with and without the OU sampling strategy: the grid of runs
(reproduce.py), the report (report.py: the results table and the tables of README.md and
docs/), the declarations (*.json) and the scripts that chose or checked things.

A package, so that its modules import each other as ``experiments.X`` and tests import them
without a sys.path line; each script also runs by path from the checkout, as the docs spell
it (``python experiments/reproduce.py ...``), or as ``python -m experiments.reproduce ...``.
Imports run one way: experiments/ -> plot.py -> ou_noise.py, and experiments/ -> trpo_ou.py ->
ou_noise.py; plot.py reads experiments/groups.json as data only.
"""
