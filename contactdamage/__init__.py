"""contactdamage: frictional contact between concrete bodies that soften by Mazars damage.

The point law (:mod:`contactdamage.mazars`), the point history
(:mod:`contactdamage.damage_state`) and the scene schema (:mod:`contactdamage.scene`) import
no DOLFINx; everything finite-element lives in
:mod:`contactdamage.problem`, :mod:`contactdamage.solver` and :mod:`contactdamage.output`.
Above them, :mod:`contactdamage.post` measures results (Hertz closed forms, alignment
measures, the inventory, tables) and :mod:`contactdamage.studies` holds the thesis's and the
verification studies that the demos run and the tests import; no physics module imports
either.
"""

__version__ = "0.1.0"
