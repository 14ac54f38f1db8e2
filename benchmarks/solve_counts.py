"""What the linear solves of a run cost, for the benchmarks: every
:class:`contactdamage.linear.KeptFactorisation` a run creates is recorded, so that its
counts (solves, factorisations, seconds) can be summed once the run is over.

    from solve_counts import contexts      # the scripts run from benchmarks/
    contexts.clear(); run...; linear.total(*contexts)
"""

from contactdamage import linear

contexts: list[linear.KeptFactorisation] = []
_init = linear.KeptFactorisation.__init__


def _recording_init(self, *args, **kwargs):
    _init(self, *args, **kwargs)
    contexts.append(self)


linear.KeptFactorisation.__init__ = _recording_init
