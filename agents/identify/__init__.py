"""The cell from its own logs: simulation-based inference of the cell's unknowns from an
identification pass (issue 33; ``surftrack-identify``, ``train/identify.py``; docs/identification.md).

One module per job, in the order of the data:

- :mod:`~agents.identify.prior`: the prior (the plausible set of ``surftrack_env/cells.py``), θ's
  layout (continuous first, then the categories, as sbi's MNPE wants), θ ↔ a cell;
- :mod:`~agents.identify.summaries`: the pass log's summaries, each reading one mechanism;
- :mod:`~agents.identify.store`: the simulations through the executor (``agents/pools.py``),
  kept per pass in atomic chunks (a further log reuses them; Ctrl-C keeps them);
- :mod:`~agents.identify.inference`: MNPE, the held-out coverage and what the pass sees, the
  misfit test and the go/no-go;
- :mod:`~agents.identify.pipeline`: logs → :class:`~agents.identify.pipeline.Identification`;
- :mod:`~agents.identify.report`: posterior.json (``surftrack-posterior/1``), report.md, plots.

sbi and torch are imported lazily, inside the functions that train or sample.
"""
