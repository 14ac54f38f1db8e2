"""Thesis scene 2: two eccentric concrete blocks in Coulomb contact, a friction sweep.

The built-in scene ``eccentric_blocks`` (the upper block eccentric on the lower one, a
uniform pressure on top, Coulomb friction mu between the blocks and on the rigid base) for
every friction coefficient and model. Measures what the thesis's tables VI.1 (local) and
VI.2 (nonlocal) report, with the sliding zones, and keeps the interface tractions against
the Coulomb limit (the thesis's fig. VI.9). ``demos/friction_sweep.py`` is its command line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contactdamage import api
from contactdamage.post.tables import SUMMARY_COLUMNS, markdown, summary_row, write_csv
from contactdamage.studies.options import scene_overrides

SCENE = "eccentric_blocks"
MUS = (0.1, 0.25, 0.3, 0.5)
MODELS = ("local", "gradient")
# Tables VI.1 and VI.2 (Cast3M): (converged at iteration, D_max, sigma_11, sigma_22,
# von Mises); None: did not converge.
THESIS = {("local", 0.1): None, ("local", 0.25): (3, 0.39, 14, 33, 32),
          ("local", 0.3): (3, 0.35, 12, 33, 32), ("local", 0.5): (2, 0.36, 8, 36, 34),
          ("gradient", 0.1): None, ("gradient", 0.25): (6, 0.41, 15, 33, 32),
          ("gradient", 0.3): (5, 0.40, 13, 33, 32), ("gradient", 0.5): (4, 0.41, 8.7, 36, 34)}

# Options: None keeps the scene file's value (mesh size 0.025 m).
DEFAULT = {"mesh_size": None, "steps": None}
QUICK = {"mesh_size": 0.05, "steps": 5}

COLUMNS = {"model": ("model", ""), "mu": ("μ", "g"), **SUMMARY_COLUMNS,
           "interface_slip_m": ("interface slip (m)", ".3f"),
           "slip_left_to_m": ("slips left of x (m)", ".3f"),
           "slip_right_from_m": ("slips right of x (m)", ".3f"),
           "base_slip_m": ("base slip (m)", ".3f"),
           "thesis_converged": ("thesis: converged", ""), "thesis_D_max": ("thesis D_max", "g")}


def overrides(model: str, mu: float, settings: dict) -> list[str]:
    """The scene overrides of one run: the options, the model, mu on both contacts."""
    return scene_overrides(settings) + [f'model.regularisation="{model}"',
                                        f"contact.0.friction={mu}", f"contact.1.friction={mu}"]


def interface_slip(summary: dict) -> float:
    """Length of the blocks' interface in slip (m): its contact width less its stick width."""
    return summary["interface_width"] - summary["interface_stick_width"]


def run(model: str, mu: float, out: Path, settings: dict, comm=None) -> tuple[dict, dict]:
    """One run: its row of the table and its interface nodes (``contact_nodes.csv`` by
    column, the interface's only).

    Args:
        model: ``local``, ``gradient`` or ``integral``.
        mu: The friction coefficient of both contacts.
        out: The results folder.
        settings: The options (``DEFAULT``, ``QUICK`` or a mix).
        comm: The communicator (``MPI.COMM_WORLD`` by default).
    """
    scene = api.scene(SCENE, *overrides(model, mu, settings))
    results = api.run(scene, out, comm=comm)
    summary, nodes = results.summary, results.contact_nodes
    interface = {k: v[nodes["interface"] == 1] for k, v in nodes.items()}
    slipping = interface["x"][interface["status"] == 2]
    centre = scene.geometry.upper_offset + 0.5 * scene.geometry.upper_width
    thesis = THESIS.get((model, mu))
    row = {
        "model": model, "mu": mu, **summary_row(summary),
        # Sliding zone: the interface length in slip, and how far in from each edge.
        "interface_slip_m": interface_slip(summary),
        "slip_left_to_m": max(slipping[slipping < centre], default=None),
        "slip_right_from_m": min(slipping[slipping > centre], default=None),
        "base_slip_m": summary["contact_width"] - summary["stick_width"],
        "wall_time_s": summary["wall_time_s"],
        "thesis_converged": "no" if thesis is None else f"iteration {thesis[0]}",
        "thesis_D_max": None if thesis is None else thesis[1],
    }
    return row, interface


def progress(row: dict) -> str:
    """One line on a run, against the thesis's."""
    status = (f"converged in {row['steps']} steps" if row["converged"]
              else f"stopped after {row['steps']} steps")
    thesis = ("" if row["thesis_D_max"] is None else
              f" (thesis: {row['thesis_converged']}, D_max {row['thesis_D_max']:g})")
    return (f"{row['model']:>8} mu = {row['mu']:<5g} {status}, {row['staggered_its']} "
            f"staggered iterations; D_max {row['D_max']:.3f}, von Mises max "
            f"{row['von_mises_MPa']:.1f} MPa, interface slip {row['interface_slip_m']:.3f} m; "
            f"{row['wall_time_s']:.1f} s" + thesis)


def write_tables(rows: list[dict], interfaces: dict, folder: Path) -> list[str]:
    """``friction_sweep.{csv,md}`` and the tractions along the interface against the
    Coulomb limit, ``friction_sweep.png`` (a model a row, a mu a column); returns the
    markdown lines. Rank 0 only.

    Args:
        rows: The rows of :func:`run`.
        interfaces: (model, mu) -> the interface nodes of :func:`run`.
        folder: Where the tables go.
    """
    write_csv(rows, folder / "friction_sweep.csv")
    lines = markdown(rows, COLUMNS)
    (folder / "friction_sweep.md").write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(dict.fromkeys(model for model, _ in interfaces))
    mus = list(dict.fromkeys(mu for _, mu in interfaces))
    fig, axes = plt.subplots(len(models), len(mus), sharex=True, sharey=True,
                             figsize=(3.2 * len(mus), 2.8 * len(models)),
                             constrained_layout=True, squeeze=False)
    for i, model in enumerate(models):
        for j, mu in enumerate(mus):
            nodes, ax = interfaces[model, mu], axes[i, j]
            ax.plot(nodes["x"], nodes["pressure"] / 1e6, "k-", label="normal p")
            ax.plot(nodes["x"], np.abs(nodes["tangential_traction"]) / 1e6, "o-", ms=2.5,
                    label="tangential |t|")
            ax.plot(nodes["x"], nodes["mu_p"] / 1e6, "--", label="Coulomb limit μp")
            ax.set_title(f"{model}, μ = {mu:g}", fontsize=9)
            ax.set_xlabel("x (m)")
        axes[i, 0].set_ylabel("traction (MPa)")
    axes[0, 0].legend(fontsize=7)
    fig.savefig(folder / "friction_sweep.png", dpi=110)
    return lines
