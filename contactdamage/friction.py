"""Coulomb friction against rigid obstacles, on the slip increment of the load step.

A ``[[contact]]`` entry with ``friction = mu > 0`` gets a tangential term next to its
normal one (:mod:`contactdamage.contact`); with ``mu = 0`` nothing of this module enters
the forms. Conventions are those of ``docs/contact.md``:

* ``nu`` is the obstacle's unit normal (into the body), ``T = I - nu (x) nu`` the tangential
  projector, ``n`` the body's outward normal;
* the slip increment of the step is the tangential displacement relative to the obstacle
  since the last converged step,
  ``du_T = T (u - u_n - (lambda - lambda_n) m)``, with ``u_n`` (:attr:`Friction.u_committed`)
  and ``lambda_n`` committed by :meth:`Friction.commit` (called by
  ``problem.commit_history()``) and ``m`` the obstacle's ``motion``;
* the friction traction ``t_T`` is the tangential traction the obstacle exerts on the
  body; in the residual (internal - external) it enters as ``- int t_T . v t ds``;
* Coulomb: ``|t_T| <= mu p``, ``t_T = -|t_T| du_T / |du_T|`` when slipping.

Penalty: ``t_T = proj_{mu p}(-k du_T)``, ``k = gamma E / h`` (the normal stiffness),
``p = k <-g>_+``.

Nitsche (Chouly, Hild & Renard): ``sigma_T(w) = T sigma(w) n`` (the damaged stress),
``P_T(u) = sigma_T(u) - gamma_h du_T``, ``P_T^theta(v) = theta sigma_T(v) - gamma_h T v`` and
the term

    int (1 / gamma_h) proj_{mu p}(P_T(u)) . P_T^theta(v) t ds
        - int (theta / gamma_h) sigma_T(u) . sigma_T(v) t ds

with ``p = -[P_n]_-`` the Nitsche pressure. At the exact solution ``proj(P_T) = sigma_T`` and
the term is ``- int sigma_T . v t ds``: consistent. With ``theta = 0`` and ``sigma_T`` dropped
it is the penalty term.

``proj_r(x) = x`` if ``|x| <= r`` else ``r x / |x|`` is written with ``ufl.conditional`` so
that ``ufl.derivative`` gives the semismooth (generalised) Jacobian of each branch. The
norm is ``sqrt(x . x + eps^2)`` with ``eps = 1e-20 E``, far below any traction of interest:
it only keeps ``0 / 0`` out of an open contact point where ``x = 0`` and ``r = 0``.
"""

from __future__ import annotations

import contextlib

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import ufl
from dolfinx import fem

from contactdamage import compat

# eps of the guarded norm, relative to Young's modulus (see the module notes).
NORM_GUARD = 1e-20
# Nodal status: slip where |t_trial| >= (1 - SLIP_TOLERANCE) mu p.
SLIP_TOLERANCE = 1e-8

OPEN, STICK, SLIP = 0, 1, 2


def project_disc(x, radius, eps):
    """``x`` projected on the disc (2D: the interval) of radius ``radius >= 0``, in UFL.

    The test compares squares, ``x . x <= radius^2``, so the tie ``x = 0``, ``radius = 0``
    (a node just touching, with no slip yet) takes the stick branch, as ``g = 0`` counts as
    active for the normal part: the first Newton iterate of a step then has the full
    tangential stiffness instead of none.
    """
    norm = ufl.sqrt(ufl.dot(x, x) + eps * eps)
    return ufl.conditional(ufl.le(ufl.dot(x, x), radius * radius), x, radius * x / norm)


class Friction:
    """The friction terms of the pairs with ``friction > 0``, their history and sensors.

    Args:
        contact: The :class:`contactdamage.contact.RigidContact` being built.
    """

    def __init__(self, contact):
        self.contact = contact
        p = contact.problem
        self.problem = p
        self.mesh = contact.mesh
        self.comm = contact.comm
        self.gdim = contact.gdim
        # The history fields exist only once a pair with friction is added (_allocate): a
        # frictionless contact carries none of this.
        self.u_committed = None
        self.load_committed = fem.Constant(self.mesh, PETSc.ScalarType(0.0))
        self.S = None
        # Per penalty pair: its committed spring stretch (one nodal field per component) and
        # the UFL -t_T / k that commit() projects onto it. Each pair holds its own: two
        # obstacles on one facet group (a beam on two rollers), or two groups sharing a
        # corner node, would otherwise share one spring there.
        self.stretches: list[list[fem.Function]] = []
        self._stretch_terms = []
        self.pairs = []  # the pairs with friction
        # Two bodies: (committed copy, live field) of the counterpart's displacement at the
        # slave points, committed with u_n (see contactdamage.pairing).
        self.references: list[tuple[fem.Function, fem.Function]] = []
        self._nodal_forms = None
        self._step_start = None  # (u_n, lambda_n) of the last converged step, for the sensors

    @property
    def active(self) -> bool:
        return bool(self.pairs)

    def _allocate(self) -> None:
        """The committed displacement u_n and the space of the penalty pairs' committed
        elastic stretch of the tangential spring (Lagrange of the displacement's degree)."""
        if self.u_committed is not None:
            return
        p = self.problem
        self.u_committed = fem.Function(p.V, name="u_committed")
        self.S = compat.scalar_space(self.mesh, "CG", p.scene.model.degree)

    def obstacle_step(self, obstacle):
        """The rigid obstacle's displacement since the last converged step (UFL vector)."""
        lam = self.problem.load_factor
        return (obstacle.motion_scale(lam) - obstacle.motion_scale(self.load_committed)) \
            * obstacle._motion

    def term(self, pair, nu, gamma_h, pressure, n, theta=None, reference_step=None):
        """The friction residual of one pair (``theta`` None: penalty), and its fields.

        Args:
            pair: The contact pair (``spec``, ``ds``, and ``obstacle`` for a rigid one).
            nu: Unit normal of the counterpart, pointing into the slave body.
            gamma_h: Penalty (or Nitsche) stiffness ``gamma E / h``.
            pressure: The pair's contact pressure ``p >= 0`` (UFL).
            n: The slave's outward facet normal.
            theta: Nitsche's ``theta``, or None for penalty.
            reference_step: The counterpart's displacement since the last converged step,
                at the slave points (UFL vector); None: the rigid obstacle's motion.

        Returns:
            ``(traction_term, own_term)``: the part that is the traction ``t_T`` acting on
            the slave (``- int t_T . T v``, the counterpart feels its reaction) and Nitsche's
            slave-only consistency part (``0`` for penalty). Their sum is the residual.

        Sets ``pair.tangential_traction`` (UFL vector ``t_T``), ``pair.friction_trial``
        (the trial traction it projects), ``pair.start_traction`` (penalty: the spring's
        traction at the step's start; Nitsche: None), ``pair.slip`` (``du_T``),
        ``pair.trial_excess`` (``|trial| - mu p``, > 0 where slipping) and ``pair.mu_p``.
        """
        self._allocate()
        p = self.problem
        u, t = p.u, p.thickness
        v = ufl.TestFunction(p.V)
        mu = fem.Constant(self.mesh, PETSc.ScalarType(pair.spec.friction))
        if pair.spec.friction_from > 0:  # frictionless up to that load factor
            start = fem.Constant(self.mesh, PETSc.ScalarType(pair.spec.friction_from))
            mu = ufl.conditional(ufl.gt(p.load_factor, start), mu, 0)
        T = ufl.Identity(self.gdim) - ufl.outer(nu, nu)
        if reference_step is None:
            reference_step = self.obstacle_step(pair.obstacle)
        slip = ufl.dot(T, u - self.u_committed - reference_step)
        eps = NORM_GUARD * self.contact.E
        radius = mu * pressure
        if theta is None:
            fields = [fem.Function(self.S, name=f"stretch{len(self.stretches)}_{i}")
                      for i in range(self.gdim)]
            self.stretches.append(fields)
            stretch = ufl.dot(T, ufl.as_vector(fields))
            trial = -gamma_h * (stretch + slip)
            traction = project_disc(trial, radius, eps)
            term = -ufl.dot(traction, v) * t * pair.ds
            own = 0
            self._stretch_terms.append((pair, fields, -traction / gamma_h))
            start = -gamma_h * stretch  # the spring's traction at the step's start
        else:
            def sigma_T(w):
                return ufl.dot(T, ufl.dot(self.contact.stress(w), n))

            trial = sigma_T(u) - gamma_h * slip
            traction = project_disc(trial, radius, eps)
            # (1/gamma_h) proj(P_T) . (theta sigma_T(v) - gamma_h T v) - (theta/gamma_h)
            # sigma_T(u) . sigma_T(v): the traction -proj(P_T) . T v and the rest.
            term = -ufl.dot(traction, ufl.dot(T, v)) * t * pair.ds
            own = theta / gamma_h * ufl.dot(traction - sigma_T(u), sigma_T(v)) * t * pair.ds
            # No traction at the step's start in these forms: sigma_T(u_n) is no proxy where
            # the node slipped (the beam on rollers' energy error: 8 % instead of 5 %).
            start = None
        pair.tangential_traction = traction
        pair.start_traction = start
        pair.friction_trial = trial
        pair.slip = slip
        pair.mu_p = radius
        pair.trial_excess = ufl.sqrt(ufl.dot(trial, trial) + eps * eps) - radius
        # 2D tangent: nu rotated by -90 degrees ((1, 0) for a plane with nu = (0, 1)).
        pair.tangent = ufl.as_vector((nu[1], -nu[0])) if self.gdim == 2 else None
        self.pairs.append(pair)
        return term, own

    def finalise(self) -> None:
        """Forms of the sensors, once every pair's term is built."""
        t = self.problem.thickness
        self._force_forms = [[fem.form(pair.tangential_traction[i] * t * pair.ds)
                              for i in range(self.gdim)] for pair in self.pairs]
        # Per penalty pair: its fields, slave nodes, lumped mass and projection forms.
        self._springs = []
        if self._stretch_terms:
            w = ufl.TestFunction(self.S)
            ds = ufl.Measure("ds", domain=self.mesh,
                             subdomain_data=self.problem.mesh_data.facet_tags,
                             metadata=self.contact.metadata)
            for q, fields, e in self._stretch_terms:
                mass = _assemble(fem.form(w * ds(q.tag)))
                nodes = np.flatnonzero(mass > 0)
                forms = [fem.form(e[i] * w * ds(q.tag)) for i in range(self.gdim)]
                self._springs.append((fields, nodes, mass[nodes], forms))

    def _history_fields(self) -> list[fem.Function]:
        if not self.active:
            return []
        return [self.u_committed, *(f for fields in self.stretches for f in fields),
                *(c for c, _ in self.references)]

    def _state(self):
        return (float(self.load_committed.value),
                [f.x.array.copy() for f in self._history_fields()])

    def _set_state(self, state) -> None:
        self.load_committed.value = state[0]
        for f, values in zip(self._history_fields(), state[1], strict=True):
            f.x.array[:] = values

    def exchange_state(self, store, prefix: str) -> None:
        """Hand the committed history and the state the last step started from (see
        :meth:`_as_stepped`) to a checkpoint store, or take them up from one
        (:meth:`DamageProblem.exchange_state`)."""
        if not self.active:
            return
        fields = self._history_fields()
        self.load_committed.value = store.number(f"{prefix}load",
                                                 float(self.load_committed.value))
        for i, f in enumerate(fields):
            store.function(f"{prefix}history{i}", f)
        if not store.number(f"{prefix}started", self._step_start is not None):
            self._step_start = None
            return
        load = store.number(f"{prefix}start_load", self._step_start and self._step_start[0])
        start = []
        for i, f in enumerate(fields):
            scratch = fem.Function(f.function_space)
            if not store.reading:
                scratch.x.array[:] = self._step_start[1][i]
            store.function(f"{prefix}start{i}", scratch)
            start.append(scratch.x.array.copy())
        self._step_start = (load, start)

    # --- predictor ------------------------------------------------------------------------

    def predict(self, lam: float, target: float) -> None:
        """Predictor of a step in which a frictional obstacle starts to move.

        The previous increment (the solver's predictor) knows nothing of a motion that
        starts in this step (``contact.motion_from`` between ``lam`` and ``target``). The
        first Newton iterate would then see the whole obstacle increment as a trial slip,
        far past ``mu p / k`` for any realistic ``k``, guess slip everywhere and cycle.
        Instead the body is moved with the obstacle's increment, except the dofs held by
        Dirichlet conditions: the contact starts in stick and Newton finds the elastic
        response. Only pairs with friction, and only the obstacles that start in this step.
        """
        shift = np.zeros(self.gdim)
        for pair in self.pairs:
            ob = getattr(pair, "obstacle", None)  # None: a two-body pair
            if ob is not None and ob.motion_from > 0 and lam <= ob.motion_from < target:
                shift += (ob.motion_scale(target) - ob.motion_scale(lam)) * ob.motion
        if not shift.any():
            return
        u = self.problem.u.x.array
        held = np.zeros(u.shape, dtype=bool)
        for bc in self.problem.bcs:
            held[bc.dof_indices()[0]] = True
        moved = (u.reshape(-1, self.gdim) + shift).ravel()
        u[~held] = moved[~held]
        compat.scatter_forward(self.problem.u)

    # --- history ------------------------------------------------------------------------

    def commit(self) -> None:
        """The converged step's displacement and load factor become ``u_n``, ``lambda_n``.

        The state the step started from is kept for the sensors, which are read after the
        commit and report the step's slip increment and traction (see :meth:`_as_stepped`).
        """
        if not self.active:
            return
        self._step_start = self._state()
        # The spring's stretch -t_T / k at the converged state, a lumped nodal projection:
        # it is the same on both facets of a node (stick: the previous stretch plus the slip
        # increment; slip: mu g along the slip, whatever k), so the projection loses nothing.
        # All are computed before any stretch or u_n moves (t_T depends on them).
        new = []
        for fields, nodes, mass, forms in self._springs:
            for form in forms:
                values = np.zeros_like(fields[0].x.array)
                values[nodes] = _assemble(form)[nodes] / mass
                new.append(values)
        for f, values in zip((f for fields, *_ in self._springs for f in fields), new,
                             strict=True):
            f.x.array[:] = values
            compat.scatter_forward(f)
        self.u_committed.x.array[:] = self.problem.u.x.array
        for committed, live in self.references:
            committed.x.array[:] = live.x.array
        self.load_committed.value = float(self.problem.load_factor.value)

    @contextlib.contextmanager
    def _as_stepped(self):
        """Evaluate with ``u_n``, ``lambda_n`` of the start of the last converged step.

        After :meth:`commit` the forms would see a zero increment; the sensors report the
        converged step instead. Before any commit (a state set up by hand) nothing changes.
        """
        if self._step_start is None:
            yield
            return
        saved = self._state()
        self._set_state(self._step_start)
        try:
            yield
        finally:
            self._set_state(saved)

    # --- sensors --------------------------------------------------------------------------

    def pair_forces(self) -> dict[int, float]:
        """The magnitude of each frictional pair's tangential resultant (N), by its
        ``[[contact]]`` index."""
        forces = {}
        with self._as_stepped():
            for pair, forms in zip(self.pairs, self._force_forms, strict=True):
                f = np.array([self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)
                              for form in forms])
                forces[pair.index] = float(np.linalg.norm(f))
        return forces

    def force(self) -> float:
        """Tangential contact force: the sum over pairs of the resultant's magnitude (N)."""
        return sum(self.pair_forces().values())

    def _nodes(self):
        """Lumped nodal projections, pair by pair (same space, masses and facets as the
        contact sensors)."""
        nodes = self.contact._slave_nodes()
        if self._nodal_forms is None:
            w = ufl.TestFunction(nodes.S)
            ds = ufl.Measure("ds", domain=self.mesh,
                             subdomain_data=self.problem.mesh_data.facet_tags,
                             metadata=self.contact.metadata)
            quantities = {
                "tangential_traction": lambda q: ufl.dot(q.tangential_traction, q.tangent),
                "slip": lambda q: ufl.dot(q.slip, q.tangent),
                "trial_excess": lambda q: q.trial_excess,
                "mu_p": lambda q: q.mu_p,
            }
            # Per part of the contact sensors; None for a frictionless pair (its nodes read
            # zeros).
            frictional = {id(q) for q in self.pairs}
            self._nodal_forms = [
                {name: fem.form(f(part.pair) * w * ds(part.pair.tag))
                 for name, f in quantities.items()} if id(part.pair) in frictional else None
                for part in nodes.parts]
            prefix = self.contact.field_prefix
            self._fields = {name: fem.Function(nodes.S, name=f"{prefix}_{name}")
                            for name in ("tangential_traction", "slip", "trial_excess",
                                         "status")}
            self._out = None
            if self.problem.scene.model.degree > 1:
                S1 = compat.scalar_space(self.mesh, "CG", 1)
                self._out = {name: fem.Function(S1, name=f"{prefix}_{name}")
                             for name in ("tangential_traction", "slip", "status")}
        return nodes

    def nodal(self) -> dict[str, np.ndarray]:
        """Tangential traction ``t_T . tau``, slip increment ``du_T . tau``, trial excess
        ``|trial| - mu p`` and status (0 open, 1 stick, 2 slip), with the contact sensors'
        ``x``, ``contact`` and ``pressure``: one row per pair and owned slave node of it
        (:meth:`contactdamage.contact.FacetTerms.nodal`).

        ``tau = (nu_y, -nu_x)`` is the 2D tangent ((1, 0) on a plane with ``nu = (0, 1)``).
        A node is open where its contact pressure is 0, slipping where the trial traction
        reaches the disc, ``|trial| >= (1 - 1e-8) mu p``, sticking otherwise. The output
        fields take at a node the traction summed over its pairs, and the slip, trial excess
        and status of the pair that presses it most.
        """
        nodes = self._nodes()
        per = self._per_pair(nodes)
        out = {"x": nodes.x, "contact": nodes.pair_index,
               "pressure": np.concatenate(per["pressure"]),
               "mu_p": np.concatenate(per["mu_p"]),
               "tangential_traction": nodes.rows(per["tangential_traction"],
                                                 self._fields["tangential_traction"], "sum")}
        # The pair that presses a node most gives its slip, excess and status fields.
        pressing = np.full(nodes.pressure.x.array.shape, -1.0)
        owner = np.zeros(pressing.shape, dtype=int)
        for i, (part, pressure) in enumerate(zip(nodes.parts, per["pressure"], strict=True)):
            more = pressure > pressing[part.slave]
            pressing[part.slave[more]] = pressure[more]
            owner[part.slave[more]] = i
        for name in ("slip", "trial_excess", "status"):
            f = self._fields[name]
            f.x.array[:] = 0.0
            for i, (part, v) in enumerate(zip(nodes.parts, per[name], strict=True)):
                mine = owner[part.slave] == i
                f.x.array[part.slave[mine]] = v[mine]
            compat.scatter_forward(f)
            out[name] = np.concatenate(per[name])
        return out

    def _per_pair(self, nodes) -> dict[str, list[np.ndarray]]:
        """The nodal quantities of :meth:`nodal` and the contact pressure, an array per part
        of the contact sensors ``nodes`` (zeros for a frictionless pair)."""
        per = {name: [] for name in ("tangential_traction", "slip", "trial_excess", "mu_p")}
        with self._as_stepped():
            for part, forms in zip(nodes.parts, self._nodal_forms, strict=True):
                for name in per:
                    per[name].append(nodes.project(part, forms[name]) if forms is not None
                                     else np.zeros(len(part.slave)))
        per["pressure"] = nodes.per_pair("pressure")
        per["status"] = []
        for pressure, excess, mu_p in zip(per["pressure"], per["trial_excess"], per["mu_p"],
                                          strict=True):
            status = np.where(pressure > 0, STICK, OPEN)
            status[(pressure > 0) & (excess >= -SLIP_TOLERANCE * mu_p)] = SLIP
            per["status"].append(status.astype(float))
        return per

    def gathered(self) -> dict[str, np.ndarray]:
        """:meth:`nodal` of the slave nodes of all ranks (2D: ``x`` is the first coordinate),
        on every rank (each node once: its owner lists it), for profiles along a contact."""
        nodes = self.nodal()
        out = {k: np.concatenate(self.comm.allgather(nodes[k]))
               for k in ("pressure", "tangential_traction", "slip", "status")}
        out["x"] = np.concatenate(self.comm.allgather(nodes["x"][:, 0]))
        return out

    def stick_width(self) -> float:
        """Length of slave boundary in stick (2D, all pairs with friction), in m.

        The indicator ``-(|trial| - mu p)`` is positive where sticking; along each facet it
        is interpolated linearly between the nodes, as for the contact width. Open nodes
        have ``mu p = 0``, so their indicator is ``<= 0``.
        """
        nodes = self._nodes()
        per = self._per_pair(nodes)
        indicators = [np.where(p > 0, -e, np.minimum(-e, 0.0)) for p, e in
                      zip(per["pressure"], per["trial_excess"], strict=True)]
        return nodes.positive_length(indicators, self.comm)

    def output_fields(self) -> list[fem.Function]:
        """CG1 fields ``<prefix>_tangential_traction``, ``<prefix>_slip`` (the increment of
        the last step) and ``<prefix>_status`` (0 open, 1 stick, 2 slip); the prefix is
        ``contact`` against rigid obstacles, ``interface`` between two bodies."""
        self.nodal()
        fields = [self._fields[n] for n in ("tangential_traction", "slip", "status")]
        if self._out is None:
            return fields
        out = list(self._out.values())
        for target, source in zip(out, fields, strict=True):
            target.interpolate(source)
        return out


def _assemble(form) -> np.ndarray:
    """Assembled vector (owned and ghost entries, ghosts summed in), as a numpy copy."""
    import dolfinx.fem.petsc as fem_petsc

    b = fem_petsc.assemble_vector(form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    with b.localForm() as local:
        values = local.array_r.copy()
    b.destroy()
    return values
