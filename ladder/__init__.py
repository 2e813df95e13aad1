"""The ladder: a Hydra application that runs numbered experiment steps and writes metric tables.

``python -m ladder step=17 scene=sponza`` runs one step; ``python -m ladder -m ...`` sweeps;
``python -m ladder --list`` lists the steps and whether they can run here; ``python -m ladder.aggregate
<dir>`` builds one table over every run under a results folder.  See ``results/README.md``.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
