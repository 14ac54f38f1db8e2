"""The energy balance of the bulk, step by step: the check of a path where no closed form is.

For Mazars' secant law ``sigma = (1 - D) C:eps`` the work done on the bodies by every force
acting on them (supports, loads, contact tractions) splits into the stored energy and the
damage dissipation: ``dW = sigma:d(eps) = d(Psi) + Y dD`` with ``Psi = 1/2 (1 - D) eps:C:eps``
and ``Y = 1/2 eps:C:eps``. Integrated over a step with the trapezoidal rule,

    W += 1/2 (f_n + f_{n+1}) . (u_{n+1} - u_n),      f = int sigma(u):eps(v) t dx,
    Phi_d += int 1/2 (Y_n + Y_{n+1}) (D_{n+1} - D_n) t dx,

``W = Psi + Phi_d`` holds to O(step^2); a step that jumps across a snap-back to a far branch
violates it at O(1). The contact terms are not in ``f`` (they act on the bulk from outside),
so the balance holds with contact and friction alike; the friction dissipation and the
penalty's stored energy are the difference between this work and the loads' own work, and
are not split out here.
"""

from __future__ import annotations

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
import ufl
from dolfinx import fem

from contactdamage import compat


class EnergyBalance:
    """Work on the bulk, stored energy and damage dissipation of the converged steps.

    Args:
        problem: The damage problem; :meth:`record` is called after each committed step.

    Attributes:
        work: ``W`` (J, or J/m in 2D: per unit thickness times the thickness).
        stored: ``Psi`` of the last committed state.
        dissipated: ``Phi_d``.
    """

    def __init__(self, problem):
        self.problem = problem
        p = problem
        self.u_prev = fem.Function(p.V)
        self.D_prev = fem.Function(p.Q)
        t = p.thickness
        stored, dissipation = 0, 0
        for b in p.bodies:
            def energy_density(u, b=b):
                return 0.5 * ufl.inner(p.effective_stress(u, b.params), ufl.sym(ufl.grad(u)))
            stored += (1 - p.D) * energy_density(p.u) * t * p.dx(b.tag)
            dissipation += (0.5 * (energy_density(self.u_prev) + energy_density(p.u))
                            * (p.D - self.D_prev) * t * p.dx(b.tag))
        self._stored = fem.form(stored)
        self._dissipation = fem.form(dissipation)
        self._f = fem_petsc.create_vector(p.internal_form)
        self._f_prev = self._f.duplicate()
        self._f_prev.zeroEntries()
        self.work = self.stored = self.dissipated = 0.0

    def _scalar(self, form) -> float:
        return self.problem.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def record(self) -> tuple[float, float, float]:
        """Add the step just committed; returns ``(W, Psi, Phi_d)``. Collective."""
        p = self.problem
        f = self._f
        with f.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(f, p.internal_form)
        f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        du = compat.petsc_vec(p.u).copy()
        du.axpy(-1.0, compat.petsc_vec(self.u_prev))
        self._f_prev.axpy(1.0, f)
        self.work += 0.5 * self._f_prev.dot(du)  # owned entries: each dof counted once
        du.destroy()
        self.dissipated += self._scalar(self._dissipation)
        self.stored = self._scalar(self._stored)
        f.copy(self._f_prev)
        self.u_prev.x.array[:] = p.u.x.array
        self.D_prev.x.array[:] = p.D.x.array
        return self.work, self.stored, self.dissipated

    def destroy(self) -> None:
        self._f.destroy()
        self._f_prev.destroy()
