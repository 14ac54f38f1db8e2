"""Frictionless contact of deformable bodies against rigid obstacles: gap, UFL terms, sensors.

Each ``[[contact]]`` entry of a scene pairs a facet group of the mesh (the slave facets)
with a rigid obstacle given by its signed distance ``phi``: a plane through ``point`` with
unit normal ``n_obs`` pointing to the body's side, ``phi(y) = (y - point) . n_obs``, or a
circle of centre ``c`` and radius ``R`` with the body outside (``phi = |y - c| - R``) or
inside (``phi = R - |y - c|``). The obstacle translates by ``load_factor * motion`` (or from
``motion_from`` on, :meth:`Obstacle.motion_scale`).

Conventions (checked by the tests of ``tests/test_contact.py``):

* gap ``g(u) = phi(x + u - load_factor * motion)``, positive when open; its unit normal
  ``nu = grad phi`` points from the obstacle into the body, so ``dg/du . v = nu . v``;
* contact pressure ``p >= 0``; the obstacle pushes the body with the traction ``p nu``;
* the problem's residual is ``R(u; v) = internal - external``, so a contact traction
  enters it as ``- int p (nu . v) t ds`` (``t`` the thickness).

Penalty: ``p = k <-g>_+`` with ``k = gamma E / h``, ``h`` the diameter of the facet's cell
(``ufl.CellDiameter``). The term is ``- int k <-g>_+ (nu . v) t ds``: the derivative of the
energy ``1/2 int k <-g>_+^2 t ds``.

Nitsche (Chouly, Hild & Renard 2015), with ``gamma_h = gamma E / h`` and the normal stress
``sigma_n(w) = - nu . sigma(w) n`` (``n`` the outward normal of the body; equal to
``n . sigma n`` where ``nu = -n``): ``P(u) = sigma_n(u) + gamma_h g(u)``,
``P_theta(v) = theta sigma_n(v) + gamma_h nu . v`` and the term

    int (1 / gamma_h) [P(u)]_- P_theta(v) t ds - int (theta / gamma_h) sigma_n(u) sigma_n(v) t ds

with ``[x]_- = min(x, 0)``; the pressure is ``p = -[P(u)]_-``. Chouly-Hild write
``P = sigma_n - gamma_h (u_n - g_0)``: their ``u_n - g_0`` is minus our gap, so the two are
the same; and the sign of the term is that of a traction in ``internal - external``. With
``theta = 0`` and ``sigma_n`` dropped, the term reduces to the penalty one.

``sigma`` is the stress of the bulk, ``(1 - D) C:eps``. ``D`` lives at quadrature points,
which a facet integral cannot see (a Quadrature element has no trace), so the facet
terms use ``D_cell``, the quadrature-weighted mean of ``D`` over the cell the facet belongs
to, refreshed from ``D`` before every residual evaluation (:meth:`RigidContact.sync_damage`).
On P1 triangles there is one point per cell, so ``D_cell`` is ``D`` itself; on P2 and
quadrilaterals it is the cell mean, exact for the mean stress of the cell.

Active set: ``g = 0`` (and ``P = 0``) counts as active, through ``ufl.conditional(le(., 0))``
whose derivative takes the active branch there: a body held only by contact starts with
``g = 0`` and would otherwise have a singular first Newton step.

Quadrature: the contact integrals use the Gauss-Lobatto-Legendre rule on facets, whose
points include the facet's end nodes (2 points for P1, 3 for P2, exact for ``sigma(u) n . v``
of the same degree, so Nitsche stays consistent). Nodal points are what make the first
step of a curved body touching a plane at one node non-singular: at ``u = 0`` only that
node has ``g = 0``, and a Gauss point next to it would see ``g > 0``.
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import basix
import ufl
from dolfinx import fem

from contactdamage import compat, friction
from contactdamage.scene import Contact, SceneError
from contactdamage.sensors import positive_length

# An initial overlap smaller than this fraction of the mesh's extent is rounding.
OVERLAP_TOLERANCE = 1e-8


# --- the obstacle's signed distance, in UFL and in numpy -----------------------------------


class Obstacle:
    """A rigid obstacle of one contact entry: signed distance and normal, UFL and numpy.

    Args:
        spec: The scene's contact entry.
        mesh: The mesh (for the UFL constants).
        load_factor: The problem's load factor constant; the obstacle moves by
            ``load_factor * spec.motion``.
    """

    def __init__(self, spec: Contact, mesh, load_factor: fem.Constant):
        gdim = mesh.geometry.dim
        self.kind = spec.obstacle
        self.side = 1.0 if spec.side == "outside" else -1.0
        self.load_factor = load_factor
        self.motion = np.array(spec.motion or (0.0,) * gdim, dtype=float)
        self.motion_from = float(spec.motion_from)
        self._motion = fem.Constant(mesh, PETSc.ScalarType(tuple(self.motion)))
        if self.kind == "plane":
            normal = np.array(spec.normal, dtype=float)
            self.normal = normal / np.linalg.norm(normal)
            self.origin = np.array(spec.point, dtype=float)
            self._normal = fem.Constant(mesh, PETSc.ScalarType(tuple(self.normal)))
        else:
            self.origin = np.array(spec.centre, dtype=float)
            self.radius = spec.radius
            self._radius = fem.Constant(mesh, PETSc.ScalarType(self.radius))
        self._origin = fem.Constant(mesh, PETSc.ScalarType(tuple(self.origin)))

    def motion_scale(self, load_factor):
        """The fraction of ``motion`` reached at ``load_factor`` (UFL or float).

        ``load_factor`` itself, or with ``motion_from = a > 0`` (a two-stage load: the
        obstacle rests until ``a``) ``max(load_factor - a, 0) / (1 - a)``.
        """
        if self.motion_from == 0.0:
            return load_factor
        a = self.motion_from
        if isinstance(load_factor, float):
            return max(load_factor - a, 0.0) / (1.0 - a)
        return ufl.max_value(load_factor - a, 0.0) / (1.0 - a)

    def distance_ufl(self, y):
        """Signed distance and unit normal (into the body) at points ``y``, as UFL."""
        d = y - self._origin - self.motion_scale(self.load_factor) * self._motion
        if self.kind == "plane":
            return ufl.dot(d, self._normal), self._normal
        r = ufl.sqrt(ufl.dot(d, d))
        return self.side * (r - self._radius), self.side * d / r

    def distance(self, y: np.ndarray, load_factor: float) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (N,) and unit normal (N, gdim) at points ``y`` (N, gdim)."""
        d = y - self.origin - self.motion_scale(load_factor) * self.motion
        if self.kind == "plane":
            return d @ self.normal, np.broadcast_to(self.normal, d.shape)
        r = np.linalg.norm(d, axis=1)
        return self.side * (r - self.radius), self.side * d / r[:, None]


# --- one contact entry ----------------------------------------------------------------------


@dataclass
class ContactPair:
    """One ``[[contact]]`` entry on the mesh.

    Attributes:
        index: Position in the scene's contact array (for error keys).
        spec: The entry.
        obstacle: Its obstacle.
        tag: Facet tag value of the slave group.
        facets: Local indices of the slave facets on this rank (owned and ghost).
        ds: Contact measure of the slave facets (GLL quadrature).
        pressure: UFL contact pressure p(u) >= 0 on the slave facets.
        trial_pressure: UFL ``-P(u)`` (Nitsche) or ``-k g(u)`` (penalty), whose positive
            part is the pressure.
        gap: UFL gap g(u).
        normal: UFL obstacle normal nu(u).
        stiffness: UFL penalty (or Nitsche) stiffness ``gamma E / h``.
    """

    index: int
    spec: Contact
    obstacle: Obstacle
    tag: int
    facets: np.ndarray
    ds: object
    pressure: object = None
    trial_pressure: object = None
    gap: object = None
    normal: object = None
    stiffness: object = None

    @property
    def key(self) -> str:
        return f"contact[{self.index}]"


class FacetTerms:
    """What the contact terms of both kinds share: the DG0 material fields their facet
    integrals evaluate, the stress, the overlap tolerance and the nodal sensors.

    A subclass sets ``problem``, ``mesh``, ``comm``, ``gdim``, ``metadata`` (the contact
    quadrature), ``pairs`` (each with ``tag``, ``facets``, ``pressure``, ``trial_pressure``
    and ``gap``) and ``_nodal = None``, and calls :meth:`_material_fields`.
    """

    field_prefix = "contact"  # of the output fields (pairs of two bodies: "interface")

    def _material_fields(self) -> None:
        """DG0 copies of E, lambda, mu and D per cell: what the facet terms can evaluate."""
        p = self.problem
        self.W = compat.scalar_space(self.mesh, "DG", 0)
        self._cell_dofs = compat.dofmap_array(self.W).ravel()
        self.E = fem.Function(self.W, name="E")
        self.lame_lambda = fem.Function(self.W, name="lambda")
        self.lame_mu = fem.Function(self.W, name="mu")
        for b in p.bodies:
            dofs = self._cell_dofs[b.cells]
            self.E.x.array[dofs] = b.params.E
            self.lame_lambda.x.array[dofs] = b.params.lame_lambda
            self.lame_mu.x.array[dofs] = b.params.lame_mu
        self.D_cell = fem.Function(self.W, name="D_cell")
        self._weights = p.qweights / p.qweights.sum()
        self.sync_damage()

    def sync_damage(self) -> None:
        """Refresh ``D_cell`` (the cell mean of the quadrature damage ``D``); local + ghosts."""
        means = self.problem.D.x.array.reshape(-1, self.problem.nq) @ self._weights
        self.D_cell.x.array[self._cell_dofs] = means

    def stress(self, w):
        """The bulk's stress ``(1 - D_cell) C:eps(w)`` with per-cell material constants."""
        params = types.SimpleNamespace(lame_lambda=self.lame_lambda, lame_mu=self.lame_mu)
        return (1 - self.D_cell) * self.problem.effective_stress(w, params)

    def normal_term(self, spec: Contact, gap, nu, k, n, v, ds) -> tuple:
        """The normal contact term of one pair: one form for rigid obstacles and two bodies.

        Penalty: ``p = k <-g>_+``. Nitsche (slave-sided): ``P = sigma_n(u) + k g``,
        ``p = <-P>_+``, with ``sigma_n(w) = -nu . sigma(w) n`` the slave's normal stress.

        Args:
            spec: The ``[[contact]]`` entry (``method``, ``theta``).
            gap: UFL gap ``g(u)``; nu: the normal it is measured along (into the slave);
            k: the stiffness ``gamma E / h``; n: the slave's facet normal; v: the test
                function; ds: the pair's contact measure.

        Returns:
            ``(pressure, trial, traction, own, theta)``: the pressure ``p >= 0``, the trial
            pressure (``-k g`` or ``-P``: its positive part is ``p``), the traction's virtual
            work ``-p nu . v t ds`` (for two bodies it goes through ``(I - P)^T``), and
            Nitsche's consistency and symmetry term ``theta / k (P_- - sigma_n(u))
            sigma_n(v) t ds``, which stays on the slave (None for the penalty); ``theta``
            is a Constant on the mesh (``None`` with the penalty).
        """
        t, u = self.problem.thickness, self.problem.u
        theta = own = None
        if spec.method == "penalty":
            trial = -k * gap
            pressure = ufl.conditional(ufl.le(gap, 0), trial, 0)  # g = 0 counts as active
        else:
            theta = fem.Constant(self.mesh, PETSc.ScalarType(spec.theta))

            def sigma_n(w):
                return -ufl.dot(nu, ufl.dot(self.stress(w), n))

            P = sigma_n(u) + k * gap
            P_minus = ufl.conditional(ufl.le(P, 0), P, 0)  # P = 0 counts as active
            pressure, trial = -P_minus, -P
            own = theta / k * (P_minus - sigma_n(u)) * sigma_n(v) * t * ds
        return pressure, trial, -pressure * ufl.dot(nu, v) * t * ds, own, theta

    def overlap_tolerance(self) -> float:
        """An initial overlap below this (m) is rounding: OVERLAP_TOLERANCE x the extent."""
        x = self.mesh.geometry.x
        extent = self.comm.allreduce(float(np.ptp(x[:, 0]) + np.ptp(x[:, 1])) if len(x) else 0.0,
                                     op=MPI.MAX)
        return OVERLAP_TOLERANCE * extent

    # --- sensors ----------------------------------------------------------------------------

    def nodal(self) -> dict[str, np.ndarray]:
        """Contact pressure, trial pressure and gap at the slave nodes owned by this rank.

        The nodal value of a facet quantity ``f`` is its lumped projection on the
        Lagrange space of the displacement's degree, ``int f phi_i ds / int phi_i ds``
        with the contact quadrature (whose points are the nodes): the mean of the values
        the adjacent facets see at the node, weighted by their lengths. That is the
        quantity the nodal force balance sees: the facets' penalty stiffnesses (or Nitsche
        stresses) differ, so the facet values at a shared node do.

        Returns:
            ``x`` (N, gdim) node coordinates, ``contact`` (the ``[[contact]]`` index),
            ``pressure``, ``trial_pressure`` and ``gap`` (N,): N rows, one per pair and
            owned slave node of it (a node two pairs share has a row in each). ``trial_pressure``
            is ``-P`` (Nitsche) or ``-k g`` (penalty) before the positive part is taken:
            positive in contact, negative outside it, so its zero crossing is the edge of
            the contact zone.
        """
        return self._slave_nodes().values()

    def _slave_nodes(self) -> _SlaveNodes:
        """The projections of the nodal sensors (built on first use)."""
        if self._nodal is None:
            self._nodal = _SlaveNodes(self)
        return self._nodal

    def width(self) -> float:
        """Length of slave boundary where the pressure is positive, all pairs (m, 2D).

        Along each facet the trial pressure is interpolated linearly between its nodes
        (end nodes, and the midpoint for P2), so the edge of the contact zone can lie
        between nodes.
        """
        nodes = self._slave_nodes()
        return nodes.positive_length(nodes.per_pair("trial_pressure"), self.comm)

    def output_fields(self) -> list[fem.Function]:
        """CG1 fields ``<prefix>_pressure`` and ``<prefix>_gap`` (0 off the slave nodes)."""
        self.nodal()
        return self._nodal.output_fields()


class RigidContact(FacetTerms):
    """The contact terms of a problem against rigid obstacles, and their sensors.

    Built by :func:`add_terms` from a problem whose scene declares ``[[contact]]``.

    Args:
        problem: The problem (its mesh, spaces, displacement, damage, load factor).

    Raises:
        SceneError: A slave group is missing from the mesh, or a body overlaps an
            obstacle at the start.
    """

    def __init__(self, problem):
        self.problem = problem
        msh = problem.mesh
        self.mesh = msh
        self.comm = problem.comm
        self.gdim = msh.geometry.dim
        degree = problem.scene.model.degree
        # GLL with the facet's nodes among its points: 2 points (degree 1) or 3 (degree 3).
        self.metadata = {"quadrature_rule": "GLL", "quadrature_degree": 1 if degree == 1 else 3}
        self._material_fields()
        self.pairs = [self._pair(i, spec) for i, spec in enumerate(problem.scene.contacts)
                      if not spec.master]  # master bodies: contactdamage.pairing
        self._check_initial_overlap()
        self.residual = self._terms()  # UFL form: the contact part of the residual
        self._nodal = None

    # --- set-up ---------------------------------------------------------------------------

    def _pair(self, index: int, spec: Contact) -> ContactPair:
        p = self.problem
        key = f"contact[{index}]"
        boundaries = p.mesh_data.boundaries
        if spec.slave not in boundaries:
            raise SceneError(f"{key}.slave", f"no such boundary group {spec.slave!r} "
                                             f"(groups: {', '.join(boundaries) or 'none'})")
        tag = boundaries[spec.slave]
        facets = p.mesh_data.facet_tags.find(tag)
        if self.comm.allreduce(len(facets), op=MPI.SUM) == 0:
            raise SceneError(f"{key}.slave", f"boundary group {spec.slave!r} has no facets")
        ds = ufl.Measure("ds", domain=self.mesh, subdomain_data=p.mesh_data.facet_tags,
                         metadata=self.metadata)(tag)
        return ContactPair(index, spec, Obstacle(spec, self.mesh, p.load_factor), tag,
                           facets, ds)

    def _check_initial_overlap(self) -> None:
        """No slave node may start inside its obstacle (beyond rounding)."""
        p = self.problem
        tol = self.overlap_tolerance()
        coords = p.V.tabulate_dof_coordinates()[:, : self.gdim]
        fdim = self.mesh.topology.dim - 1
        for pair in self.pairs:
            dofs = fem.locate_dofs_topological(p.V, fdim, pair.facets)
            phi, _ = pair.obstacle.distance(coords[dofs], float(p.load_factor.value))
            worst = self.comm.allreduce(float(np.min(phi, initial=np.inf)), op=MPI.MIN)
            if worst < -tol:
                raise SceneError(pair.key, f"the group {pair.spec.slave!r} starts inside the "
                                           f"obstacle by {-worst:.3g} m (tolerance {tol:.1g} m)")

    # --- forms ------------------------------------------------------------------------------

    def _terms(self):
        """The contact residual of every pair (see the module notes); sets the pairs' fields."""
        p = self.problem
        u, t = p.u, p.thickness
        v = ufl.TestFunction(p.V)
        n = ufl.FacetNormal(self.mesh)
        y = ufl.SpatialCoordinate(self.mesh) + u
        terms = []
        self.friction = friction.Friction(self)
        for pair in self.pairs:
            spec = pair.spec
            g, nu = pair.obstacle.distance_ufl(y)
            gamma = fem.Constant(self.mesh, PETSc.ScalarType(spec.gamma))
            gamma_h = gamma * self.E / ufl.CellDiameter(self.mesh)
            pair.stiffness = gamma_h
            pressure, trial, traction, own, theta = self.normal_term(spec, g, nu, gamma_h, n, v,
                                                                     pair.ds)
            terms.append(traction if own is None else traction + own)
            if spec.friction > 0:
                terms.extend(self.friction.term(pair, nu, gamma_h, pressure, n, theta))
            pair.pressure, pair.trial_pressure, pair.gap, pair.normal = pressure, trial, g, nu
        self._force_forms = [[fem.form(pair.pressure * pair.normal[i] * t * pair.ds)
                              for i in range(self.gdim)] for pair in self.pairs]
        self.friction.finalise()
        return sum(terms[1:], terms[0])

    def commit(self) -> None:
        """A step converged: commit the friction history (slip reference; see friction.py)."""
        self.friction.commit()

    def add_terms(self, residual):
        """Return ``residual`` plus the contact terms (:attr:`residual`)."""
        return residual + self.residual

    # --- sensors ----------------------------------------------------------------------------

    def force_vectors(self) -> list[np.ndarray]:
        """Resultant of the contact tractions on the body, per pair, (gdim,) in N."""
        return [np.array([self.comm.allreduce(fem.assemble_scalar(f), op=MPI.SUM)
                          for f in forms]) for forms in self._force_forms]

    def pair_forces(self) -> dict[int, float]:
        """The magnitude of each pair's normal resultant (N), by its ``[[contact]]`` index."""
        return {pair.index: float(np.linalg.norm(f))
                for pair, f in zip(self.pairs, self.force_vectors(), strict=True)}

    def force(self) -> float:
        """Normal contact force: the sum over pairs of the resultant's magnitude (N)."""
        return sum(self.pair_forces().values())



class _SlaveNodes:
    """Lumped projection of facet quantities onto the slave nodes of the displacement space,
    pair by pair.

    The space is scalar Lagrange of the displacement's degree and the mass is lumped with
    the contact quadrature (GLL), whose points are those nodes: a pair's nodal value is the
    (length-weighted) mean of the values its adjacent facets' quadrature sees there. Each
    pair has its own rows: two obstacles that touch one facet group (a beam on two rollers),
    or two groups that share a corner node, report each its own pressure and gap there.
    The output fields combine the pairs at a node: the pressures add up, the trial pressure
    is the largest and the gap the smallest (the nearest obstacle's).
    """

    NAMES = ("pressure", "trial_pressure", "gap")

    def __init__(self, contact: FacetTerms):
        import dolfinx.fem.petsc as fem_petsc

        self._fem_petsc = fem_petsc
        msh = contact.mesh
        tdim = msh.topology.dim
        self.gdim = contact.gdim
        degree = contact.problem.scene.model.degree
        self.S = S = compat.scalar_space(msh, "CG", degree)
        w = ufl.TestFunction(S)
        ds = ufl.Measure("ds", domain=msh, subdomain_data=contact.problem.mesh_data.facet_tags,
                         metadata=contact.metadata)
        prefix = contact.field_prefix
        self.pressure = fem.Function(S, name=f"{prefix}_pressure")
        self.trial_pressure = fem.Function(S, name=f"{prefix}_trial_pressure")
        self.gap = fem.Function(S, name=f"{prefix}_gap")
        self._scratch = fem.Function(S)
        self._out = None
        if degree > 1:  # XDMF stores fields of the mesh's own degree
            S1 = compat.scalar_space(msh, "CG", 1)
            self._out = [fem.Function(S1, name=f"{prefix}_{n}") for n in ("pressure", "gap")]
        coords = S.tabulate_dof_coordinates()[:, : self.gdim]
        # The dofs along each owned slave facet (end, [midpoint,] end), for the widths.
        cell_type = compat.basix_cell(msh)
        ref_facets = basix.topology(cell_type)[tdim - 1]
        num_vertices = len(basix.topology(cell_type)[0])
        msh.topology.create_connectivity(tdim - 1, tdim)
        msh.topology.create_connectivity(tdim, tdim - 1)
        f2c = msh.topology.connectivity(tdim - 1, tdim)
        c2f = msh.topology.connectivity(tdim, tdim - 1)
        num_owned = msh.topology.index_map(tdim - 1).size_local
        self.parts = []
        for pair in contact.pairs:
            mass = self._assemble(fem.form(w * ds(pair.tag)))
            slave = np.flatnonzero(mass > 0)
            dofs = []
            for facet in pair.facets[pair.facets < num_owned]:
                cell = f2c.links(facet)[0]
                local = int(np.flatnonzero(c2f.links(cell) == facet)[0])
                ends = ref_facets[local]
                along = [ends[0], num_vertices + local, ends[-1]] if degree == 2 else ends
                dofs.append(S.dofmap.cell_dofs(cell)[along])
            facet_dofs = np.array(dofs, dtype=np.int32).reshape(-1, degree + 1)
            self.parts.append(types.SimpleNamespace(
                pair=pair, slave=slave, mass=mass[slave],
                forms={name: fem.form(getattr(pair, name) * w * ds(pair.tag))
                       for name in self.NAMES},
                facet_dofs=facet_dofs,
                facet_lengths=np.linalg.norm(coords[facet_dofs[:, -1]]
                                             - coords[facet_dofs[:, 0]], axis=1)))
        self.x = np.concatenate([coords[q.slave] for q in self.parts])
        self.pair_index = np.concatenate([np.full(len(q.slave), float(q.pair.index))
                                          for q in self.parts])

    def _assemble(self, form) -> np.ndarray:
        b = self._fem_petsc.assemble_vector(form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        values = b.array_r.copy()
        b.destroy()
        return values

    def project(self, part, form) -> np.ndarray:
        """A facet form's lumped nodal values at one pair's owned slave nodes."""
        return self._assemble(form)[part.slave] / part.mass

    def per_pair(self, name: str) -> list[np.ndarray]:
        """The nodal values of one of :attr:`NAMES`, an array per pair."""
        return [self.project(q, q.forms[name]) for q in self.parts]

    def rows(self, values: list[np.ndarray], field: fem.Function, how: str) -> np.ndarray:
        """The pairs' nodal ``values`` (one array per part) as rows, and in ``field`` (ghosts
        too; 0 off the slave nodes) combined at a node by ``how``: "sum", "max" or "min"."""
        start = {"sum": 0.0, "max": -np.inf, "min": np.inf}[how]
        combined = np.full(field.x.array.shape, start)
        for q, v in zip(self.parts, values, strict=True):
            if how == "sum":
                combined[q.slave] += v
            else:
                op = np.maximum if how == "max" else np.minimum
                combined[q.slave] = op(combined[q.slave], v)
        field.x.array[:] = np.where(np.isfinite(combined), combined, 0.0)
        compat.scatter_forward(field)
        return np.concatenate(values)

    def positive_length(self, values: list[np.ndarray], comm) -> float:
        """Length of slave boundary where the pairs' nodal ``values`` (one array per part)
        are positive, summed over the pairs (all ranks)."""
        total = 0.0
        for q, v in zip(self.parts, values, strict=True):
            f = self._scratch
            f.x.array[:] = 0.0
            f.x.array[q.slave] = v
            compat.scatter_forward(f)
            total += positive_length(f.x.array, q, comm)
        return total

    def values(self) -> dict[str, np.ndarray]:
        per = {name: self.per_pair(name) for name in self.NAMES}
        return {"x": self.x, "contact": self.pair_index,
                "pressure": self.rows(per["pressure"], self.pressure, "sum"),
                "trial_pressure": self.rows(per["trial_pressure"], self.trial_pressure, "max"),
                "gap": self.rows(per["gap"], self.gap, "min")}

    def output_fields(self) -> list[fem.Function]:
        fields = [self.pressure, self.gap]
        if self._out is None:
            return fields
        for target, source in zip(self._out, fields, strict=True):
            target.interpolate(source)
        return self._out


def add_terms(problem, residual):
    """Attach a :class:`RigidContact` to ``problem`` as ``problem.contact``, extend the residual.

    Args:
        problem: A problem whose scene declares ``[[contact]]``.
        residual: Its residual form so far (internal minus external work).

    Returns:
        The residual with the contact terms.
    """
    problem.contact = RigidContact(problem)
    return problem.contact.add_terms(residual)

