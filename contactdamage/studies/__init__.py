"""The thesis's and the verification studies, one module each.

A study module holds its scene overrides and options as data (``DEFAULT`` and ``QUICK``,
settled by the one ``--quick`` rule of :mod:`~contactdamage.studies.options`), the functions
that run it (on :mod:`contactdamage.api`, or on the problem itself where it measures a live
one) and measure what it measures, the thesis's reference values it compares with, and the
function that writes its table. The demos in ``demos/`` are command lines over these modules;
the tests import their overrides and measurements.

- :mod:`~contactdamage.studies.block`: thesis scene 1, the block (``block_compression.py``)
- :mod:`~contactdamage.studies.friction_sweep`: thesis scene 2, mu x model
- :mod:`~contactdamage.studies.mesh_alignment`: thesis scene 3, left and right diagonals
- :mod:`~contactdamage.studies.refinement`: thesis scene 4, refinement at the contact
- :mod:`~contactdamage.studies.brazilian`: thesis scene 5, the splitting test
- :mod:`~contactdamage.studies.hertz`: Hertz, a cylinder on a rigid plane
- :mod:`~contactdamage.studies.mindlin`: Cattaneo-Mindlin's stick zone
- :mod:`~contactdamage.studies.objectivity`: mesh objectivity, the notched bar
- :mod:`~contactdamage.studies.alignment_probe`: a symmetric alignment probe
- :mod:`~contactdamage.studies.economy`: what each scene instantiates (``model_economy.py``)

Each module's demo is ``demos/<module>.py`` unless named.

The measures they share (Hertz closed forms, alignment measures, the inventory, tables) are
in :mod:`contactdamage.post`.
"""
