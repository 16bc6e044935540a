"""Experiments that show the method works: definitions, runner, tables and figures.

- :mod:`wamqp.experiments.cases`: what is run (goal, method, plant, variation);
- :mod:`wamqp.experiments.runner`: runs cases (in worker processes), metrics;
- :mod:`wamqp.experiments.report`: the markdown tables of ``docs/results.md``;
- :mod:`wamqp.experiments.plots`: the PNG figures.

Entry point: ``tools/experiments.py`` (``make experiments``).
"""
