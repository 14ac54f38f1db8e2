"""The three scenes of about 1e5 dofs that the cost benchmarks (newton_cost.py, glue.py)
profile: elastic contact, two damaging bodies, damage under friction.

    from large_cases import CASES   # the scripts run from benchmarks/

Each case: (scene, overrides at about 1e5 dofs, overrides at about 1e4 dofs for --quick).
The frictional block runs the staggered loop, so that its Jacobians change by the damage
between solves, to well below its peak (the local model localises on the fine mesh nearer
the peak, and its steps are cut).
"""

_FRICTIONAL = ['solver.scheme="staggered"', "loading.value=-0.8e-3", "loading.steps=8",
               "solver.energy_tolerance=0.0"]

CASES = {
    "hertz (Nitsche, elastic)": ("hertz", ["geometry.fine_size=4.5e-5"],
                                 ["geometry.fine_size=1.25e-4"]),
    "eccentric blocks (gradient, two-body)": (
        "eccentric_blocks", ['model.regularisation="gradient"', "geometry.mesh_size=0.005"],
        ['model.regularisation="gradient"', "geometry.mesh_size=0.0125"]),
    "frictional block (local, staggered)": (
        "block_compression_friction", _FRICTIONAL + ["geometry.mesh_size=0.0045"],
        _FRICTIONAL + ["geometry.mesh_size=0.015"]),
}
