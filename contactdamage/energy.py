"""The energy balance of a run, step by step: the check of a path where no closed form is.

Two balances are kept, both integrated over each step with the trapezoidal rule.

The bulk. For Mazars' secant law ``sigma = (1 - D) C:eps`` the work done on the bodies by
every force acting on them (supports, loads, contact tractions) splits into the stored
energy and the damage dissipation: ``dW_b = sigma:d(eps) = d(Psi) + Y dD`` with
``Psi = 1/2 (1 - D) eps:C:eps`` and ``Y = 1/2 eps:C:eps``:

    W_b += 1/2 (f_n + f_{n+1}) . (u_{n+1} - u_n),      f = int sigma(u):eps(v) t dx,
    Phi_d += int 1/2 (Y_n + Y_{n+1}) (D_{n+1} - D_n) t dx.

For this law the trapezoidal rules leave an exact remainder, point by point:

    W_b - Psi - Phi_d = -sum_steps int 1/4 (D_{n+1} - D_n) de:C:de t dx,   de = eps_{n+1} - eps_n,

so the bulk's balance error is a measure of the step where damage grows (the damage
increment times the strain increment squared), not of equilibrium: O(step^2) summed along a
path, O(1) for a step that jumps across a snap-back.

The contact interfaces. A contact traction is carried by the penalty's springs between the
body and a rigid obstacle (or the other body): the work the obstacle does on them as it
moves, less the work they do on the bodies, is the energy they store plus the friction
dissipation. Tangentially, by the trapezoidal rule,

    W_o += 1/2 (F_n + F_{n+1}) . (m_{n+1} - m_n),      F = int t_T t ds,
    W_c += 1/2 (c_n + c_{n+1}) . (u_{n+1} - u_n),      c = the friction forces on the dofs,
    Phi_f += int 1/2 (t_T,n + t_T) . (x - t_T) / k t ds,

with ``m`` the obstacle's motion, ``x = t_T,n - k du_T`` the trial tangential traction of the
step and ``(x - t_T) / k = -`` the slip of the step beyond the spring's stretch (the return
mapping's plastic slip, which ``t_T`` opposes). The trapezoidal rules then leave no
remainder at the spring: its work along the step, ``1/2 (t_T,n + t_T) . du_T``, is the change
of its energy ``|t_T|^2 / (2 k)``, ``1/2 (t_T,n + t_T) . (t_T - t_T,n) / k``, plus ``Phi_f``
of the step, exactly; an elastic body that slips on a plane balances to rounding
(the end traction alone, ``t_T . (x - t_T) / k``, would count the first slipping step's
dissipation twice). With Nitsche's method, which has no spring and no traction at the step's
start in its forms, ``Phi_f`` takes the end traction alone. A normal spring is elastic, and its
force ``k <-g>_+`` is piecewise linear along the step (a node that closes its gap within the
step starts pushing only then), so its work along the step is exactly the change of its
energy ``1/2 k <-g>_+^2``: the trapezoidal rule would count the whole closing of the gap at
the end force (the Brazilian cylinder's first step by 8 %). The interface stores

    Psi_c = int (1/2 k <-g>_+^2 + |t_T|^2 / (2 k)) t ds.

With Nitsche's method the interface has no spring (``sigma_n = -p``, ``t_T = sigma_T``,
consistent): the normal and tangential tractions both go through the trapezoidal rule, and
``Psi_c`` holds the small penetration of the discrete solution only.

The external work ``W = W_b - W_c + W_o + (Psi_N - Psi_N,0)`` (loads, supports, moving
obstacles; ``Psi_N`` the penalty pairs' normal spring energy) then equals
``Psi + Psi_c + Phi_d + Phi_f`` to O(step^2) along a path, while a step that jumps across a
snap-back to a far branch violates it at O(1).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
import ufl
from dolfinx import fem

from contactdamage import compat
from contactdamage.friction import NORM_GUARD


@dataclass
class Energies:
    """The energies after a step (J, or J/m in 2D: per unit thickness times the thickness)."""

    external_work: float
    stored_energy: float
    contact_energy: float
    damage_dissipation: float
    friction_dissipation: float

    @property
    def error(self) -> float:
        """``|W - Psi - Psi_c - Phi_d - Phi_f| / |W|`` (0 before any work is done)."""
        rest = (self.stored_energy + self.contact_energy + self.damage_dissipation
                + self.friction_dissipation)
        return abs(self.external_work - rest) / abs(self.external_work) \
            if self.external_work else 0.0


def _interface_forms(contact, thickness):
    """UFL of one contact object's pairs (see the module notes).

    Returns:
        ``(normal_energy, other_energy, dissipation, penalty_normal, resultants)``: the
        penalty pairs' normal spring energy, the rest of ``Psi_c``, ``Phi_f`` of the step,
        the penalty pairs' normal term of the residual (taken out of the trapezoidal
        contact forces: those springs are integrated exactly), and per moving rigid
        obstacle the resultant of its trapezoidal tractions (forms per component). Each
        UFL entry is 0 where no pair contributes.
    """
    v = ufl.TestFunction(contact.problem.V)
    normal_energy = other_energy = dissipation = penalty_normal = 0
    resultants = []
    for pair in contact.pairs:
        k, ds = pair.stiffness, pair.ds
        penalty = pair.spec.method == "penalty"
        penetration = ufl.conditional(ufl.lt(pair.gap, 0), -pair.gap, 0)
        spring = 0.5 * k * penetration**2 * thickness * ds
        traction = 0 if penalty else pair.pressure * pair.normal
        if penalty:
            normal_energy += spring
            penalty_normal += -pair.pressure * ufl.dot(pair.normal, v) * thickness * ds
        else:
            other_energy += spring
        if pair.spec.friction > 0:
            t_T, x = pair.tangential_traction, pair.friction_trial
            if penalty:
                other_energy += ufl.dot(t_T, t_T) / (2 * k) * thickness * ds
            # The step's slip beyond the spring's stretch, at its mean traction (Nitsche: at
            # its end traction, the only one its forms hold).
            start = pair.start_traction
            mean = t_T if start is None else 0.5 * (start + t_T)
            dissipation += ufl.dot(mean, x - t_T) / k * thickness * ds
            traction = traction + t_T
        obstacle = getattr(pair, "obstacle", None)  # None: a two-body pair
        if obstacle is not None and np.any(obstacle.motion) and not isinstance(traction, int):
            resultants.append((obstacle, [fem.form(traction[i] * thickness * ds)
                                          for i in range(len(obstacle.motion))]))
    return normal_energy, other_energy, dissipation, penalty_normal, resultants


def displacement_potential(problem):
    """The potential ``Pi(u)`` whose gradient is the displacement residual with the damage
    frozen: a merit for the energy line search of a failed Newton solve
    (:class:`contactdamage.solver.SecondTry`), or None where the residual has none.

    ``Pi = Psi(u; D) - W_load(u) + sum_pairs int (1/2 k <-g>_+^2 + phi(x)) t ds``, with the
    pressure load's work ``W_load`` and, on a frictional pair, the regularised Coulomb
    potential of the step's trial traction ``x``: ``|x|^2 / (2 k)`` inside the disc of radius
    ``r = mu p``, ``(r |x| - r^2 / 2) / k`` outside. Its gradient at fixed ``r`` is the
    residual (``-proj_r(x)`` is the derivative of ``phi``); ``r`` follows the pressure of the
    iterate and is not differentiated, so with friction ``Pi`` is a merit, not a variational
    principle (Coulomb's law has none). None under a Newton scheme (D follows u: the
    residual is not the gradient of ``Psi``) or with a Nitsche pair (no potential for
    ``theta != 1``).
    """
    p = problem
    if p.newton:
        return None
    contacts = [c for c in (p.contact, p.pairing) if c is not None]
    if any(pair.spec.method != "penalty" for c in contacts for pair in c.pairs):
        return None
    t = p.thickness
    total = sum((1 - p.D) * 0.5 * ufl.inner(p.effective_stress(p.u, b.params),
                                            ufl.sym(ufl.grad(p.u))) * t * p.dx(b.tag)
                for b in p.bodies)
    lo = p.scene.loading
    if lo.kind == "pressure":  # the residual's + p n . v: its potential + p n . u
        n = ufl.FacetNormal(p.mesh)
        tag = p.mesh_data.boundaries[lo.group]
        total += p.load_scale * lo.value * ufl.dot(n, p.u) * t * p.ds(tag)
    for c in contacts:
        for pair in c.pairs:
            k = pair.stiffness
            penetration = ufl.conditional(ufl.le(pair.gap, 0), -pair.gap, 0)
            total += 0.5 * k * penetration**2 * t * pair.ds
            if pair.spec.friction > 0:
                x, r = pair.friction_trial, pair.mu_p
                xx = ufl.dot(x, x)
                norm = ufl.sqrt(xx + (NORM_GUARD * c.E) ** 2)
                phi = ufl.conditional(ufl.le(xx, r * r), xx / (2 * k),
                                      (r * norm - 0.5 * r * r) / k)
                total += phi * t * pair.ds
    return fem.form(total)


def _form(expression):
    """``fem.form`` of a UFL form, or None for the 0 of an empty sum."""
    return None if isinstance(expression, int) else fem.form(expression)


class EnergyBalance:
    """The energies of the converged steps (see the module notes).

    Args:
        problem: The damage problem; :meth:`record` is called after each committed step.

    Attributes:
        stored: ``Psi`` of the bulk at the last committed state.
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
        # IMPL-EX: the energy of the gap between the point law's damage at the step's
        # displacement and the extrapolated one the step was solved with.
        self._lag = None if not p.implex else fem.form(sum(
            energy_density(p.u, b) * abs(p.D_implicit - p.D) * t * p.dx(b.tag)
            for b in p.bodies))
        de = ufl.sym(ufl.grad(p.u - self.u_prev))
        self._remainder = fem.form(sum(
            0.25 * (p.D - self.D_prev) * ufl.inner(p.effective_stress(p.u - self.u_prev,
                                                                      b.params), de)
            * t * p.dx(b.tag) for b in p.bodies))
        self.remainder = 0.0  # the bulk's closed-form remainder, summed over the steps
        self._f = fem_petsc.create_vector(p.internal_form)
        self._f_prev = self._f.duplicate()
        self._f_prev.zeroEntries()
        # The contact objects: rigid obstacles, then two bodies (each may be None).
        self._contacts = [(c, pairing) for c, pairing in ((p.contact, False), (p.pairing, True))
                          if c is not None]
        normal_energy = other_energy = friction = 0
        self._resultants = []
        self._rigid_trapezoid = self._pairing_normal = None
        for c, pairing in self._contacts:
            normal, other, phi_f, penalty_normal, resultants = _interface_forms(c, t)
            normal_energy, other_energy = normal_energy + normal, other_energy + other
            friction = friction + phi_f
            self._resultants += resultants
            if pairing:  # added through (I - P)^T after the pairing's residual
                self._pairing_normal = _form(-penalty_normal)
            else:
                self._rigid_trapezoid = fem.form(c.residual if isinstance(penalty_normal, int)
                                                 else c.residual - penalty_normal)
        self._normal_energy = _form(normal_energy)
        self._other_energy = _form(other_energy)
        self._friction = _form(friction)
        self._c = self._f.duplicate()
        self._c_prev = self._f.duplicate()
        self._c_prev.zeroEntries()
        self._F_prev = [np.zeros(len(ob.motion)) for ob, _ in self._resultants]
        self._lam_prev = 0.0
        self.bulk_work = self.obstacle_work = self.contact_work = 0.0
        self.stored = self.damage = self.friction = 0.0

    def _scalar(self, form) -> float:
        return self.problem.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def _as_stepped(self):
        """The friction forms evaluated on the step just committed (see friction.py)."""
        stack = contextlib.ExitStack()
        for c, _ in self._contacts:
            stack.enter_context(c.friction._as_stepped())
        return stack

    def _trapezoid_forces(self) -> PETSc.Vec:
        """``c``: the contact forces on the dofs that go through the trapezoidal rule: minus
        the contact residual, less the penalty pairs' normal springs."""
        p, c = self.problem, self._c
        with c.localForm() as local:
            local.set(0.0)
        if self._rigid_trapezoid is not None:
            fem_petsc.assemble_vector(c, self._rigid_trapezoid)
        c.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if p.pairing is not None:
            p.pairing.add_residual(c)
            if self._pairing_normal is not None:
                p.pairing.add_traction(c, self._pairing_normal)
        c.scale(-1.0)
        return c

    def step_too_coarse(self, tolerance: float) -> str:
        """Why the step just solved (not yet committed) is too coarse for the energy
        tolerance ("" if it is not). Collective.

        Its closed-form remainder ``eta = 1/4 int dD de:C:de`` must be at most ``tolerance``
        of the damage it dissipates, or keep the run's summed remainder within
        ``tolerance`` of ``Phi_d + tolerance * Psi`` after it. The damage dissipation is
        the measure because the external work never falls below it, while past a peak the
        stored energy is released (docs/solver.md); the small share of ``Psi`` lets the
        first damaging step pass (from zero strain ``eta`` equals its dissipation, whatever
        its size).
        """
        eta = self._scalar(self._remainder)
        dissipated, measure = self._measure(tolerance)
        if eta <= tolerance * dissipated or self.remainder + eta <= tolerance * measure:
            return ""
        return (f"the step's energy remainder, {eta:.3g} J, is above solver.energy_tolerance "
                f"= {tolerance:g} of the {dissipated:.3g} J it dissipates and would bring the "
                f"run's to {(self.remainder + eta) / measure:.2g} of its damage dissipation")

    def lag(self, tolerance: float) -> tuple[float, float]:
        """IMPL-EX: the step's lag behind its point law, ``int Y |D_law - D~| t dx`` with
        ``D~`` the extrapolated damage it was solved with, and what it is measured against:
        the damage dissipation so far and of the step, plus ``tolerance * Psi`` (which lets
        the step where damage starts pass when it is small). Collective."""
        return self._scalar(self._lag), self._measure(tolerance)[1]

    def _measure(self, tolerance: float) -> tuple[float, float]:
        """The damage dissipation of the step just solved, and what a step's error is
        measured against: ``Phi_d`` after it plus ``tolerance * Psi``. Collective."""
        dissipated = self._scalar(self._dissipation)
        return dissipated, self.damage + dissipated + tolerance * self._scalar(self._stored)

    def record(self) -> Energies:
        """Add the step just committed. Collective."""
        p = self.problem
        f = self._f
        with f.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(f, p.internal_form)
        f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        du = compat.petsc_vec(p.u).copy()
        du.axpy(-1.0, compat.petsc_vec(self.u_prev))
        self._f_prev.axpy(1.0, f)
        self.bulk_work += 0.5 * self._f_prev.dot(du)  # owned entries: each dof counted once
        self.damage += self._scalar(self._dissipation)
        self.remainder += self._scalar(self._remainder)
        self.stored = self._scalar(self._stored)
        f.copy(self._f_prev)
        contact_energy = normal_spring = 0.0
        if self._contacts:
            lam = float(p.load_factor.value)
            with self._as_stepped():
                c = self._trapezoid_forces()
                self._c_prev.axpy(1.0, c)
                self.contact_work += 0.5 * self._c_prev.dot(du)
                c.copy(self._c_prev)
                for i, (obstacle, forms) in enumerate(self._resultants):
                    F = np.array([self._scalar(form) for form in forms])
                    step = obstacle.motion_scale(lam) - obstacle.motion_scale(self._lam_prev)
                    self.obstacle_work += 0.5 * (self._F_prev[i] + F) @ obstacle.motion * step
                    self._F_prev[i] = F
                if self._normal_energy is not None:
                    normal_spring = self._scalar(self._normal_energy)
                contact_energy = normal_spring
                if self._other_energy is not None:
                    contact_energy += self._scalar(self._other_energy)
                if self._friction is not None:
                    self.friction += self._scalar(self._friction)
            self._lam_prev = lam
        du.destroy()
        self.u_prev.x.array[:] = p.u.x.array
        self.D_prev.x.array[:] = p.D.x.array
        work = self.bulk_work - self.contact_work + self.obstacle_work + normal_spring
        return Energies(work, self.stored, contact_energy, self.damage, self.friction)

    # The sums and last values a checkpoint keeps (the same on every rank).
    _SUMS = ("remainder", "bulk_work", "obstacle_work", "contact_work", "stored", "damage",
             "friction", "_lam_prev")

    def exchange_state(self, store) -> None:
        """Hand the balance so far to a checkpoint store, or take it up from one."""
        store.function("balance_u_prev", self.u_prev)
        store.function("balance_D_prev", self.D_prev)
        store.vector("balance_f_prev", self._f_prev, self.problem.V)
        store.vector("balance_c_prev", self._c_prev, self.problem.V)
        for k in self._SUMS:
            setattr(self, k, store.number(f"balance_{k.lstrip('_')}", getattr(self, k)))
        F_prev = store.number("balance_F_prev", [F.tolist() for F in self._F_prev])
        self._F_prev = [np.array(F, dtype=float) for F in F_prev]

    def destroy(self) -> None:
        for vec in (self._f, self._f_prev, self._c, self._c_prev):
            vec.destroy()
