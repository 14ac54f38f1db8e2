"""Post-processing: measures of results and the tables the studies write, no physics.

- :mod:`~contactdamage.post.hertz`: Hertz and Cattaneo-Mindlin closed forms, fits of a
  pressure profile and of a stick zone (numpy only).
- :mod:`~contactdamage.post.alignment`: damage fields compared on a grid, band orientation,
  asymmetry, cell fields read from a results folder (numpy, scipy, h5py; no DOLFINx).
- :mod:`~contactdamage.post.inventory`: what a built problem instantiates (DOLFINx).
- :mod:`~contactdamage.post.tables`: the CSV and markdown tables (standard library).

A run does not import this package; the plots of a run (``contactdamage.plots``) belong to
the results it writes and stay beside ``output.py``.
"""
