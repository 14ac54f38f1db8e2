"""What a problem instantiates: the inventory behind "model no more than a scene needs".

A local model must hold no nonlocal field, a scene without ``[[contact]]`` no contact terms,
a frictionless contact no friction terms, a rigid obstacle no second body's operator.
:func:`inventory` lists what a built :class:`contactdamage.problem.DamageProblem` holds
(sizes, fields, pairs, compiled forms) so a study can report it and a test can check it;
:mod:`contactdamage.studies.economy` runs it over the built-in scenes.
"""

from __future__ import annotations

from dolfinx import fem

# The compiled-form type: FormMetaClass subclasses in DOLFINx 0.5.2, fem.Form in 0.9.
_FORM_TYPES = tuple(t for t in (getattr(fem.forms, "FormMetaClass", None),
                                getattr(fem, "Form", None)) if isinstance(t, type))


def _forms_in(value, seen: set[int]) -> int:
    """Compiled forms in ``value`` (a form, or lists, tuples, dicts of them), each once."""
    if _FORM_TYPES and isinstance(value, _FORM_TYPES):
        if id(value) in seen:
            return 0
        seen.add(id(value))
        return 1
    if isinstance(value, dict):
        return sum(_forms_in(v, seen) for v in value.values())
    if isinstance(value, (list, tuple)):
        return sum(_forms_in(v, seen) for v in value)
    return 0


def count_forms(*objects) -> int:
    """Compiled forms held in the attributes of ``objects`` (each form counted once)."""
    seen: set[int] = set()
    return sum(_forms_in(v, seen) for obj in objects if obj is not None
               for v in vars(obj).values())


def _global_size(space) -> int:
    imap = space.dofmap.index_map
    return imap.size_global * space.dofmap.index_map_bs


def inventory(problem) -> dict:
    """What ``problem`` holds, as a flat dict (identical on every rank; collective).

    Keys: ``displacement_dofs``, ``cells``, ``quadrature_points``, ``regularisation``
    (the object's class name or ``"none"``), ``nonlocal_dofs`` (gradient field dofs, or
    integral points; 0 for a local model), ``nonlocal_nonzeros`` (integral weights),
    ``rigid_pairs``, ``two_body_pairs``, ``friction_pairs``, ``friction_terms``
    (bool: friction terms in the residual), ``friction_fields`` (the friction history
    fields u_n and the stretch exist: only with friction terms), ``nonlocal_fields`` (the
    problem holds ε̃ and ε̄ as Quadrature functions), ``damage_tangent`` (Newton's dD/dε
    field), ``forms`` (compiled forms held by the problem and its parts), ``forms_by_part``.
    """
    msh = problem.mesh
    cells = msh.topology.index_map(msh.topology.dim).size_global
    reg = problem.regularisation
    nonlocal_dofs, nonzeros = 0, 0
    if reg is not None and hasattr(reg, "V"):
        nonlocal_dofs = _global_size(reg.V)
    elif reg is not None:
        nonlocal_dofs = int(reg.num_points)
        nonzeros = int(reg.num_nonzeros)
    contact, pairing = problem.contact, problem.pairing
    friction = contact.friction if contact is not None else None
    # Friction between two bodies is the pairing's own Friction object.
    frictions = [c.friction for c in (contact, pairing) if c is not None]
    parts = {"problem": problem, "contact": contact, "friction": friction, "pairing": pairing,
             "interface_friction": pairing.friction if pairing is not None else None,
             "regularisation": reg}
    seen: set[int] = set()
    by_part = {name: sum(_forms_in(v, seen) for v in vars(obj).values())
               for name, obj in parts.items() if obj is not None}
    return {
        "displacement_dofs": problem.num_dofs(),
        "cells": cells,
        "quadrature_points": cells * problem.nq,
        "regularisation": type(reg).__name__ if reg is not None else "none",
        "nonlocal_dofs": nonlocal_dofs,
        "nonlocal_nonzeros": nonzeros,
        "rigid_pairs": len(contact.pairs) if contact is not None else 0,
        "two_body_pairs": len(pairing.entries) if pairing is not None else 0,
        "friction_pairs": sum(len(f.pairs) for f in frictions),
        "friction_terms": any(f.active for f in frictions),
        "friction_fields": any(f.u_committed is not None for f in frictions),
        "nonlocal_fields": hasattr(problem, "nonlocal_strain"),
        "damage_tangent": hasattr(problem, "G"),
        "forms": sum(by_part.values()),
        "forms_by_part": by_part,
    }
