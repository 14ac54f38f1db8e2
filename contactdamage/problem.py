"""The finite-element problem of a scene: spaces, history, UFL forms, supports and loads.

Damage lives at quadrature points. The displacement solve sees it as a frozen coefficient
``D`` of a Quadrature space, so the bulk residual is ``∫ (1 - D) C:ε(u) : ε(v) t dx``; the
Mazars point law (``contactdamage.mazars``) is fed the strains evaluated at those same
points and writes ``D`` back. The point history (trial and committed κ and D) is a
:class:`~contactdamage.damage_state.DamageState`, ``problem.state``; the committed one is
only replaced by :meth:`DamageProblem.commit_history` once a load step has converged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
import ufl
from dolfinx import fem
from dolfinx import mesh as dmesh

from contactdamage import compat, contact, linear, mazars, pairing
from contactdamage.damage_state import DamageState
from contactdamage.geometry import MeshData
from contactdamage.nonlocal_ import GradientSmoother, make_regularisation
from contactdamage.scene import COMPONENTS, ElasticParameters, Scene, SceneError, moving_contacts


def quadrature_degree(cell_name: str, degree: int) -> int:
    """Quadrature degree that integrates the bulk stiffness exactly on affine cells."""
    if cell_name in ("triangle", "tetrahedron"):
        return max(1, 2 * (degree - 1))
    return 2 * degree


@dataclass
class BodyPoints:
    """The quadrature points of one body on this rank (local and ghost cells).

    Attributes:
        name: Body name.
        tag: Cell tag value.
        params: Mazars parameters of the body.
        cells: Local indices of the body's cells (owned first, then ghosts).
        points: Indices of the body's points in the quadrature arrays.
    """

    name: str
    tag: int
    params: mazars.MazarsParameters
    cells: np.ndarray
    points: np.ndarray


class CellJacobian:
    """The cell integrals of a Jacobian form, kept as a matrix while what they depend on is
    unchanged; the rest of the form (facets: contact, friction) is assembled every time.

    An elastic body's stiffness, or a damaged one's while the staggered loop holds its damage,
    is the same at every Newton iteration: assembling it is a third of an iteration's cost at
    1e5 dofs, beside its re-solve. The matrix is a function of the cell integrals'
    coefficients and constants alone, so it is reassembled exactly when one of their arrays
    differs from the copy taken at its last assembly (under a Newton scheme the damage
    follows u: every time).

    Args:
        jacobian: The Jacobian (UFL).
    """

    def __init__(self, jacobian: ufl.Form):
        from ufl.algorithms import expand_derivatives

        expanded = expand_derivatives(jacobian)
        cells = ufl.Form([i for i in expanded.integrals() if i.integral_type() == "cell"])
        rest = [i for i in expanded.integrals() if i.integral_type() != "cell"]
        self.cell_form = fem.form(cells)
        self.rest_form = fem.form(ufl.Form(rest)) if rest else None
        self._inputs = [c.x.array for c in cells.coefficients()] + [
            c.value for c in cells.constants()]
        self._seen: list[np.ndarray] | None = None  # the inputs at the last assembly
        self.matrix: PETSc.Mat | None = None
        self._target: PETSc.Mat | None = None  # the A whose pattern the matrix has
        self.assemblies = 0  # of the cell integrals

    def cell_matrix(self, bcs: list) -> PETSc.Mat:
        """The cell integrals' matrix (in the pattern of the last :meth:`assemble`'s ``A``)
        with the Dirichlet rows and columns of ``bcs`` zeroed and 1 on their diagonal
        (``bcs`` must be the same at every call)."""
        same = self._seen is not None and all(
            np.array_equal(a, b) for a, b in zip(self._inputs, self._seen, strict=True))
        if self.matrix.getComm().tompi4py().allreduce(same, op=MPI.LAND):  # assembly is
            return self.matrix  # collective: every rank decides alike
        self.matrix.zeroEntries()
        fem_petsc.assemble_matrix(self.matrix, self.cell_form, bcs=bcs)
        self.matrix.assemble()
        self._seen = [np.array(a, copy=True) for a in self._inputs]
        self.assemblies += 1
        return self.matrix

    def assemble(self, A: PETSc.Mat, bcs: list) -> None:
        """The whole Jacobian into ``A`` (assembled, its pattern holding the form's).

        The kept matrix has ``A``'s pattern (a duplicate of it, made again for another
        ``A``), so its values are copied over in one piece; the facet terms then add to
        them, and their Dirichlet diagonal is inserted as 1 over the kept 1.
        """
        # SNES hands over a new wrapper of its matrix at every call: compare the objects.
        # The reference held keeps the old one alive, so its address cannot come back as
        # that of another matrix.
        if self._target is None or self._target.handle != A.handle:
            self.destroy()
            self.matrix, self._target, self._seen = A.duplicate(), A, None
        self.cell_matrix(bcs).copy(A, PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        if self.rest_form is not None:
            fem_petsc.assemble_matrix(A, self.rest_form, bcs=bcs, diagonal=1.0)
        A.assemble()

    def destroy(self) -> None:
        if self.matrix is not None:
            self.matrix.destroy()
        self.matrix = self._target = None


class DamageProblem:
    """Spaces, history and forms of a damage scene on one mesh.

    Args:
        scene: The validated scene.
        mesh_data: Mesh with tags and group names.
    """

    def __init__(self, scene: Scene, mesh_data: MeshData):
        self.scene = scene
        self.mesh_data = mesh_data
        self.mesh = msh = mesh_data.mesh
        self.comm = msh.comm
        self.gdim = msh.geometry.dim
        self.hypothesis = scene.model.hypothesis
        self.thickness = scene.model.thickness if self.gdim == 2 else 1.0

        self.V = compat.vector_space(msh, scene.model.degree)
        self.u = fem.Function(self.V, name="displacement")
        # solver.linear_solver with "auto" resolved for this size and rank count.
        self.linear_solver = linear.solver_kind(scene, self.num_dofs(), self.comm.size)
        self.qdeg = quadrature_degree(msh.topology.cell_name(), scene.model.degree)
        self.Q = compat.quadrature_space(msh, self.qdeg)
        self.qpoints, self.qweights = compat.quadrature_points(msh, self.qdeg)
        self.nq = len(self.qweights)
        self.dx = ufl.Measure("dx", domain=msh, subdomain_data=mesh_data.cell_tags,
                              metadata={"quadrature_degree": self.qdeg,
                                        "quadrature_scheme": "default"})
        self.ds = ufl.Measure("ds", domain=msh, subdomain_data=mesh_data.facet_tags)

        self.bodies = self._locate_bodies()
        self.elastic = all(b.params.never_damages for b in self.bodies)
        num_points = compat.num_cells_with_ghosts(msh) * self.nq
        # The owned cells come first: their points are the first num_owned_points.
        self.num_owned_points = msh.topology.index_map(msh.topology.dim).size_local * self.nq
        self.D = fem.Function(self.Q, name="D")
        # Nonlocal models drive damage by an average of eps_eq; only they get these fields.
        self.regularisation = make_regularisation(
            scene.model.regularisation, msh, mesh_data.cell_tags, scene.model.length, self.qdeg,
            memory_limit=scene.model.integral_memory)
        if self.regularisation is not None:
            self._eps_eq_q = fem.Function(self.Q, name="equivalent_strain")
            self.nonlocal_strain = fem.Function(self.Q, name="nonlocal_strain")
        # The point arrays are cell-major (cell c, point q at c * nq + q); so is the
        # Quadrature dofmap of DOLFINx. Check it rather than trust it.
        if not np.array_equal(compat.dofmap_array(self.Q).ravel(), np.arange(num_points)):
            raise RuntimeError("unexpected Quadrature dof layout")

        # Newton on the local model: damage follows u inside the residual, and the Jacobian
        # gets the tangent term with G = dD/dε at the points.
        self.newton = scene.solver.scheme == "newton"
        # IMPL-EX: each step solved once with the damage extrapolated from the last two
        # steps; the point law then gives the step's history from its displacement.
        self.implex = scene.solver.scheme == "implex"
        self.D_implicit = fem.Function(self.Q, name="D_implicit") if self.implex else None
        # Newton on the gradient model is monolithic: eps_bar is an unknown beside u, and
        # D depends on both (dD/deps = G at fixed eps_bar, dD/deps_bar = H; N = deps_eq/deps).
        self.monolithic = self.newton and isinstance(self.regularisation, GradientSmoother)
        # Dissipation-controlled steps need the coupled Jacobian: Newton schemes only.
        self.dissipation_control = self.newton and scene.solver.path == "auto"
        self.state = DamageState(
            self.bodies, num_points, self.hypothesis,
            tangents="driven" if self.monolithic else "local" if self.newton else "none",
            kink_tolerance=scene.solver.kink_tolerance)
        if self.newton:
            tensor_space = compat.quadrature_tensor_space(msh, self.qdeg, (self.gdim, self.gdim))
            self.G = fem.Function(tensor_space)
        if self.monolithic:
            self._e_committed = np.zeros_like(self.regularisation.field.x.array)
            self.H = fem.Function(self.Q)
            self.N = fem.Function(tensor_space)

        self.load_factor = fem.Constant(msh, PETSc.ScalarType(0.0))
        # The loading's share of its value: the load factor, or held at 1 past loading.ramp_to.
        self.load_scale = fem.Constant(msh, PETSc.ScalarType(0.0))
        self.bcs, self.loaded_dofs = self._supports_and_load()
        self._dirichlet_gap: PETSc.Vec | None = None  # scratch of _off_dirichlet
        self.control_dofs = None
        if scene.control is not None and scene.control.kind == "opening":
            self.control_dofs = self._control_dofs()
        self.contact = None  # a contact.RigidContact when the scene declares [[contact]]
        self.pairing = None  # a pairing.TwoBodyContact when a contact has a master body
        self._forms()
        self._strain_expr = compat.expression(ufl.sym(ufl.grad(self.u)), self.qpoints)
        self._all_cells = np.arange(compat.num_cells_with_ghosts(msh), dtype=np.int32)

    # --- set-up -------------------------------------------------------------------------

    def _locate_bodies(self) -> list[BodyPoints]:
        """Match materials to cell groups; tag ghost cells too (through a DG0 scatter)."""
        names = self.mesh_data.bodies
        for body in self.scene.materials:
            if body not in names:
                raise SceneError(f"materials.{body}",
                                 f"no such body in the mesh (bodies: {', '.join(names)})")
        for body in names:
            if body not in self.scene.materials:
                raise SceneError("materials", f"body {body!r} of the mesh has no material")
        W = compat.scalar_space(self.mesh, "DG", 0)
        marker = fem.Function(W)
        tags = self.mesh_data.cell_tags
        dofs = compat.dofmap_array(W).ravel()
        marker.x.array[dofs[tags.indices]] = tags.values
        compat.scatter_forward(marker)
        cell_body = marker.x.array[dofs].astype(np.int64)
        bodies = []
        for name, tag in names.items():
            cells = np.flatnonzero(cell_body == tag).astype(np.int32)
            points = (cells[:, None] * self.nq + np.arange(self.nq)).ravel()
            bodies.append(BodyPoints(name, tag, self.scene.materials[name], cells, points))
        return bodies

    def _component_dofs(self, component: str, dim: int, entities: np.ndarray) -> np.ndarray:
        sub = self.V.sub(COMPONENTS.index(component))
        return fem.locate_dofs_topological(sub, dim, entities)

    def _facets(self, group: str, key: str) -> np.ndarray:
        boundaries = self.mesh_data.boundaries
        if group not in boundaries:
            raise SceneError(key, f"no such boundary group {group!r} "
                                  f"(groups: {', '.join(boundaries) or 'none'})")
        return self.mesh_data.facet_tags.find(boundaries[group])

    def _supports_and_load(self):
        msh, fdim = self.mesh, self.mesh.topology.dim - 1
        bcs = []
        self._ramped_supports = []  # (support, its value's Constant)
        for i, s in enumerate(self.scene.supports):
            if s.group:
                dim, entities = fdim, self._facets(s.group, f"supports[{i}].group")
            else:
                point = np.array(s.point + (0.0,) * (3 - len(s.point)))
                tol = 1e-8 * max(self.scene.geometry.width, self.scene.geometry.height)
                msh.topology.create_connectivity(0, msh.topology.dim)
                entities = dmesh.locate_entities(
                    msh, 0, lambda x, p=point, r=tol: np.linalg.norm(x.T - p, axis=1) < r)
                dim = 0
                if self.comm.allreduce(len(entities), op=MPI.SUM) == 0:
                    raise SceneError(f"supports[{i}].point", f"no mesh vertex at {list(s.point)}")
            value = PETSc.ScalarType(s.value)
            if s.ramp:  # moved by set_load
                value = fem.Constant(msh, PETSc.ScalarType(0.0))
                self._ramped_supports.append((s, value))
            for c in s.fix:
                sub = self.V.sub(COMPONENTS.index(c))
                dofs = self._component_dofs(c, dim, entities)
                bcs.append(fem.dirichletbc(value, dofs, sub))
        lo = self.scene.loading
        if lo.kind == "none":  # loaded by obstacles and ramped supports alone
            return bcs, np.zeros(0, dtype=np.int32)
        facets = self._facets(lo.group, "loading.group")
        loaded_dofs = self._component_dofs(lo.component, fdim, facets)
        if lo.kind == "displacement":
            self.imposed = fem.Constant(msh, PETSc.ScalarType(0.0))
            sub = self.V.sub(COMPONENTS.index(lo.component))
            bcs.append(fem.dirichletbc(self.imposed, loaded_dofs, sub))
        return bcs, loaded_dofs

    def _control_dofs(self) -> tuple[np.ndarray, np.ndarray]:
        """Owned dofs of the control component at the two control points (one rank each)."""
        ctl = self.scene.control
        msh = self.mesh
        msh.topology.create_connectivity(0, msh.topology.dim)
        owned = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
        tol = 1e-8 * max(self.scene.geometry.width, self.scene.geometry.height)
        found = []
        for i, p in enumerate(ctl.points):
            point = np.array(p + (0.0,) * (3 - len(p)))
            vertices = dmesh.locate_entities(
                msh, 0, lambda x, q=point, r=tol: np.linalg.norm(x.T - q, axis=1) < r)
            dofs = self._component_dofs(ctl.component, 0, vertices)
            dofs = dofs[dofs < owned]
            count = self.comm.allreduce(len(dofs), op=MPI.SUM)
            if count != 1:
                reason = (f"no mesh vertex at {list(p)}" if count == 0 else
                          f"{count} mesh vertices at {list(p)} (bodies meet there); "
                          "pick a vertex of one body")
                raise SceneError(f"control.points[{i}]", reason)
            found.append(dofs)
        return found[0], found[1]

    def control_strain(self) -> np.ndarray:
        """The driving strain of the current displacement at the owned points of the bodies
        that can damage (a copy; elastic bodies and ghost cells are left out)."""
        self.state.measure(self.strains_at_points())
        driving = self.driving_strain()
        owned = self.num_owned_points
        points = [b.points[b.points < owned] for b in self.bodies
                  if not isinstance(b.params, ElasticParameters)]
        return driving[np.concatenate(points)] if points else np.zeros(0)

    def largest(self, values: np.ndarray) -> float:
        """The largest of point values over all ranks (0 for none)."""
        return self.comm.allreduce(float(np.max(values, initial=0.0)), op=MPI.MAX)

    def control_value(self) -> float:
        """The control quantity of the current displacement and damage (all ranks).

        ``opening``: ``u_c(p2) - u_c(p1)``. ``strain``: the largest driving strain (the
        equivalent strain, or its nonlocal average) over the bodies that can damage.
        (``strain_increment`` is measured by the solver, which holds the step's start.)
        """
        if self.scene.control.kind == "strain":
            return self.largest(self.control_strain())
        first, second = self.control_dofs
        u = self.u.x.array
        local = float(np.sum(u[second]) - np.sum(u[first]))
        return self.comm.allreduce(local, op=MPI.SUM)

    def effective_stress(self, u, params: mazars.MazarsParameters):
        """Undamaged stress C:ε(u) of the model hypothesis (2D tensors in 2D)."""
        eps = ufl.sym(ufl.grad(u))
        lam, mu = params.lame_lambda, params.lame_mu
        if self.hypothesis == "plane_stress":
            lam = 2 * lam * mu / (lam + 2 * mu)
        return lam * ufl.tr(eps) * ufl.Identity(self.gdim) + 2 * mu * eps

    def _forms(self) -> None:
        v = ufl.TestFunction(self.V)
        du = ufl.TrialFunction(self.V)
        t = self.thickness
        internal = sum((1 - self.D) * ufl.inner(self.effective_stress(self.u, b.params),
                                                ufl.sym(ufl.grad(v))) * t * self.dx(b.tag)
                       for b in self.bodies)
        residual = internal
        lo = self.scene.loading
        if lo.kind == "pressure":
            n = ufl.FacetNormal(self.mesh)
            tag = self.mesh_data.boundaries[lo.group]
            residual = residual + self.load_scale * lo.value * ufl.dot(n, v) * t * self.ds(tag)
            self._load_form = fem.form(self.load_scale * lo.value * t * self.ds(tag))
            self._mean_disp_form = fem.form(self.u[COMPONENTS.index(lo.component)] * self.ds(tag))
            self._area_form = fem.form(1.0 * self.ds(tag))
        if any(not c.master for c in self.scene.contacts):
            residual = contact.add_terms(self, residual)
        if any(c.master for c in self.scene.contacts):  # its terms go in through the solver
            self.pairing = pairing.TwoBodyContact(self)
        jacobian = ufl.derivative(residual, self.u, du)
        if self.newton:
            jacobian -= sum(ufl.inner(self.effective_stress(self.u, b.params), ufl.sym(ufl.grad(v)))
                            * ufl.inner(self.G, ufl.sym(ufl.grad(du))) * t * self.dx(b.tag)
                            for b in self.bodies)
        self.internal_form = fem.form(internal)
        self.residual_form = fem.form(residual)
        self.jacobian_form = fem.form(jacobian)
        self.cell_jacobian = CellJacobian(jacobian)
        if self.monolithic:
            self._nonlocal_forms(v, du)
        if self.dissipation_control:
            self._dissipation_forms(v)

    def _dissipation_forms(self, v) -> None:
        """The damage dissipation of the step and its gradient, for dissipation control.

        ``phi = sum_b int Y (D - D_n) t dx`` with ``Y = 1/2 eps:C:eps`` (the energy release
        rate of Mazars' secant law) and ``D_n`` the committed damage. Its gradient is
        ``int ((D - D_n) sigma~(u):eps(v) + Y G:eps(v)) t dx`` over u and, monolithic,
        ``int Y H w t dx`` over eps_bar.
        """
        t = self.thickness
        self.D_committed = fem.Function(self.Q, name="D_committed")
        growth = self.D - self.D_committed
        phi, grad_u, grad_e = 0, 0, 0
        for b in self.bodies:
            sig = self.effective_stress(self.u, b.params)
            Y = 0.5 * ufl.inner(sig, ufl.sym(ufl.grad(self.u)))
            phi += Y * growth * t * self.dx(b.tag)
            grad_u += (growth * ufl.inner(sig, ufl.sym(ufl.grad(v)))
                       + Y * ufl.inner(self.G, ufl.sym(ufl.grad(v)))) * t * self.dx(b.tag)
            if self.monolithic:
                w = ufl.TestFunction(self.regularisation.field.function_space)
                grad_e += Y * self.H * w * t * self.dx(b.tag)
        self.dissipation_form = fem.form(phi)
        self.dissipation_gradient_forms = (fem.form(grad_u),
                                           fem.form(grad_e) if self.monolithic else None)

    def step_dissipation(self) -> float:
        """``phi`` of the current trial state (J/m in 2D; all ranks)."""
        return self.comm.allreduce(fem.assemble_scalar(self.dissipation_form), op=MPI.SUM)

    def _nonlocal_forms(self, v, du) -> None:
        """Residual and Jacobian blocks of the gradient equation as an unknown of Newton.

        ``R_e(w) = s (int eps_bar w + c grad eps_bar . grad w dx - int eps_eq(u) w dx)``,
        scaled by ``s = E t / l_c`` so that it is a force like the displacement residual
        (one tolerance serves both). Blocks: ``J_ue = -int sigma~(u):eps(v) H d(eps_bar) t``,
        ``J_eu = -s int N:eps(du) w``, ``J_ee = dR_e/d(eps_bar)`` (constant).
        """
        e = self.regularisation.field
        S = e.function_space
        w, de = ufl.TestFunction(S), ufl.TrialFunction(S)
        E = max(b.params.E for b in self.bodies)
        scale = fem.Constant(self.mesh, PETSc.ScalarType(E * self.thickness
                                                           / self.scene.model.length))
        c = fem.Constant(self.mesh, PETSc.ScalarType(self.regularisation.c))
        dx_exact = ufl.dx(domain=self.mesh)
        dxq = ufl.dx(domain=self.mesh, metadata={"quadrature_degree": self.qdeg,
                                                 "quadrature_scheme": "default"})
        r_e = scale * ((e * w + c * ufl.inner(ufl.grad(e), ufl.grad(w))) * dx_exact
                       - self._eps_eq_q * w * dxq)
        t = self.thickness
        j_ue = -sum(ufl.inner(self.effective_stress(self.u, b.params), ufl.sym(ufl.grad(v)))
                    * self.H * de * t * self.dx(b.tag) for b in self.bodies)
        self.nonlocal_residual_form = fem.form(r_e)
        self.coupling_forms = (fem.form(j_ue),
                               fem.form(-scale * ufl.inner(self.N, ufl.sym(ufl.grad(du)))
                                        * w * dxq),
                               fem.form(ufl.derivative(r_e, e, de)))

    # --- load -----------------------------------------------------------------------------

    def set_load(self, factor: float) -> None:
        """Set the load factor; the loading is at ``min(factor / ramp_to, 1)`` of its value.

        ``loading.ramp_to < 1`` makes a two-stage load: the loading (imposed displacement or
        pressure) is reached at ``ramp_to`` and held after, while an obstacle's motion can
        start there (``contact.motion_from``).
        """
        self.load_factor.value = factor
        ramp_to = self.scene.loading.ramp_to
        # Without a hold stage the load follows the factor, past 1 too (indirect control
        # may need it); plain runs never go past 1.
        scale = factor if ramp_to == 1 else min(factor / ramp_to, 1.0)
        self.load_scale.value = scale
        if self.scene.loading.kind == "displacement":
            self.imposed.value = scale * self.scene.loading.value
        for s, value in self._ramped_supports:
            a, b = s.ramp
            value.value = min(max((factor - a) / (b - a), 0.0), 1.0) * s.value

    def load_stages(self) -> list[float]:
        """Load factors in (0, 1) where the load program changes course (sorted).

        ``loading.ramp_to``, the ends of the supports' ramps, the contacts' ``motion_from``
        and ``friction_from``: the solver ends a step on each and does not extrapolate the
        previous increment across it (the last stage's increment is no guess for the next).
        """
        s = self.scene
        points = {s.loading.ramp_to, *(x for sup in s.supports for x in sup.ramp)}
        points |= {x for c in s.contacts for x in (c.motion_from, c.friction_from)}
        return sorted(x for x in points if 0 < x < 1)

    # --- damage ---------------------------------------------------------------------------

    def sync_coefficients(self) -> None:
        """Bring the coefficients derived from D (contact's cell-mean damage) up to date."""
        if self.contact is not None:
            self.contact.sync_damage()
        if self.pairing is not None:
            self.pairing.sync_damage()

    def strains_at_points(self) -> np.ndarray:
        """Strain tensors at every quadrature point of local and ghost cells, (N, gdim, gdim)."""
        values = compat.evaluate(self._strain_expr, self.mesh, self._all_cells)
        return values.reshape(-1, self.gdim, self.gdim)

    def update_damage(self) -> float:
        """Trial damage from the committed history and the current displacement, and
        under a Newton scheme its tangents in ``G`` (and ``H``, ``N``).

        Returns:
            The largest change of D at any point since the previous trial (all ranks).
        """
        if self.elastic:  # no body can damage: D stays 0 (no strains to evaluate)
            return 0.0
        st = self.state
        st.measure(self.strains_at_points())
        change = st.update(self.driving_strain())
        self.D.x.array[:] = st.trial.D
        # With every update, not when the Jacobian is next assembled: every residual's
        # Dirichlet lifting (assemble_residual) assembles the Jacobian form too.
        if self.newton:
            self.G.x.array[:] = st.G.ravel()
        if self.monolithic:
            self.H.x.array[:] = st.H
            self.N.x.array[:] = st.N.ravel()
        return self.comm.allreduce(change, op=MPI.MAX)

    def extrapolate_damage(self, ratio: float) -> None:
        """IMPL-EX: freeze D at the committed damage carried on at ``ratio`` times its last
        step's growth (:meth:`DamageState.extrapolated`) for the step's solve."""
        self.D.x.array[:] = self.state.extrapolated(ratio)
        self.sync_coefficients()

    def implicit_damage(self) -> None:
        """IMPL-EX, after the step's solve: the trial history from the point law at its
        displacement, into ``D_implicit``; ``D`` keeps the extrapolated damage the step is in
        equilibrium with (the stress, the forces and the energy balance are its)."""
        frozen = self.D.x.array.copy()
        self.update_damage()
        self.D_implicit.x.array[:] = self.D.x.array
        self.D.x.array[:] = frozen

    def begin_step(self, lam: float, target: float) -> None:
        """A step from load factor ``lam`` to ``target`` starts: a frictional obstacle that
        starts to move in it shifts the body with it (its predictor, see
        :meth:`contactdamage.friction.Friction.predict`), and no point is held at a kink
        of the damage law yet."""
        if self.contact is not None:
            self.contact.friction.predict(lam, target)
        self.state.begin_step()

    def held_points(self) -> tuple[int, float, float]:
        """The points held at a kink of the damage law (all ranks, owned points), the
        largest gap between a held damage and the point law, and the largest one that the
        held values' search can still close (the points at a jump of their law left out:
        :meth:`mazars.CyclingPoints.at_jump`), at the last damage update."""
        if not self.newton:
            return 0, 0.0, 0.0
        cycling = self.state.cycling
        held = cycling.held[:self.num_owned_points]
        count = self.comm.allreduce(int(held.sum()), op=MPI.SUM)
        gap = self.comm.allreduce(cycling.gap(), op=MPI.MAX)
        return count, gap, self.comm.allreduce(cycling.open_gap(), op=MPI.MAX)

    def settle_held_points(self) -> None:
        """After a converged solve: hold the held points at what their law gives there."""
        self.state.settle()

    def driving_strain(self) -> np.ndarray:
        """The strain that drives damage: eps_eq itself, or its nonlocal average."""
        if self.regularisation is None:
            return self.state.eps_eq
        self._eps_eq_q.x.array[:] = self.state.eps_eq
        if self.monolithic:  # eps_bar is an unknown of Newton: evaluate it, do not solve
            self.nonlocal_strain.x.array[:] = self.regularisation.at_quadrature_points()
        else:
            self.regularisation.regularise(self._eps_eq_q, self.nonlocal_strain)
        return self.nonlocal_strain.x.array

    def destroy(self) -> None:
        """Free the PETSc objects this problem owns (collective)."""
        if self.regularisation is not None and hasattr(self.regularisation, "destroy"):
            self.regularisation.destroy()
        if self.pairing is not None:
            self.pairing.destroy()
        self.cell_jacobian.destroy()
        if self._dirichlet_gap is not None:
            self._dirichlet_gap.destroy()

    def commit_history(self) -> None:
        """Accept the trial state as the history of the converged step."""
        self.state.commit()
        if self.dissipation_control:
            self.D_committed.x.array[:] = self.state.committed.D
        if self.monolithic:
            self._e_committed = self.regularisation.field.x.array.copy()
        if self.contact is not None:
            self.contact.commit()
        if self.pairing is not None:
            self.pairing.commit()

    def restore_history(self) -> None:
        """Drop the trial state (a step is being retried)."""
        self.state.restore()
        self.D.x.array[:] = self.state.trial.D
        if self.monolithic:
            self.regularisation.field.x.array[:] = self._e_committed

    def restore_step(self, u: PETSc.Vec) -> None:
        """Back to the last converged step after a failed one: the trial history, the
        displacement ``u`` of that step, and what the contact forms see of them."""
        self.restore_history()
        u.copy(compat.petsc_vec(self.u))
        compat.scatter_forward(self.u)
        self._follow_state()

    def _follow_state(self) -> None:
        """What the contact forms see of u and D: the master's ``P u``, the cell damage."""
        if self.pairing is not None:
            self.pairing.transfer(compat.petsc_vec(self.u))
        self.sync_coefficients()

    def exchange_state(self, store) -> None:
        """Hand the committed state (after :meth:`commit_history`; u is the stepper's) to a
        :class:`~contactdamage.checkpoint.StateWriter`, or take it up from a
        :class:`~contactdamage.checkpoint.StateReader` (u already set)."""
        self.state.exchange_state(store)
        if self.regularisation is not None:
            store.points("nonlocal_strain", self.nonlocal_strain.x.array)
            field = getattr(self.regularisation, "field", None)
            if field is not None:  # the gradient smoother's field: the next solve's guess
                store.function("regularisation_field", field)
        for name, c in (("contact", self.contact), ("pairing", self.pairing)):
            if c is not None:
                c.friction.exchange_state(store, f"{name}_")
        if not store.reading:
            return
        # What follows from the committed state, as commit_history leaves it.
        if self.dissipation_control:
            self.D_committed.x.array[:] = self.state.committed.D
        if self.monolithic:
            self._e_committed = self.regularisation.field.x.array.copy()
        self.restore_history()  # the trial state and D from it
        self._follow_state()

    # --- measurements -----------------------------------------------------------------------

    def reaction(self) -> float:
        """Resultant of the internal forces on the loaded dofs, in the loaded component (N).

        Summed over owned dofs only, then reduced, so each node counts once.
        """
        b = fem.petsc.assemble_vector(self.internal_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        owned = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
        dofs = self.loaded_dofs[self.loaded_dofs < owned]
        local = float(np.sum(b.array_r[dofs]))
        b.destroy()
        return self.comm.allreduce(local, op=MPI.SUM)

    def load_point(self) -> tuple[float, float]:
        """(displacement, force) of the curve ``output.force`` names: by default the
        loading's (imposed or mean displacement, and reaction; with ``kind = "none"`` the
        first moving obstacle's travel and push), or a ``[[contact]]`` entry's."""
        lo = self.scene.loading
        if self.scene.output.force != "load":
            return self._contact_point(int(self.scene.output.force.partition(".")[2]))
        if lo.kind == "displacement":
            return float(self.imposed.value), self.reaction()
        if lo.kind == "pressure":
            force = self.comm.allreduce(fem.assemble_scalar(self._load_form), op=MPI.SUM)
            return self._mean_displacement(), -force
        moving = moving_contacts(self.scene)
        return self._contact_point(moving[0]) if moving else (0.0, 0.0)

    def _mean_displacement(self) -> float:
        """Mean displacement of the pressure-loaded group along the load (m)."""
        area = self.comm.allreduce(fem.assemble_scalar(self._area_form), op=MPI.SUM)
        return self.comm.allreduce(fem.assemble_scalar(self._mean_disp_form), op=MPI.SUM) / area

    def _load_displacement(self) -> float:
        """The displacement that drives the run: imposed, mean under a pressure, or the first
        moving obstacle's travel (0 without one)."""
        lo = self.scene.loading
        if lo.kind == "displacement":
            return float(self.imposed.value)
        if lo.kind == "pressure":
            return self._mean_displacement()
        moving = moving_contacts(self.scene)
        return self._travel(self._rigid_pair(moving[0])) if moving else 0.0

    def _rigid_pair(self, index: int):
        """The rigid-obstacle pair of ``[[contact]]`` entry ``index`` (None: a two-body
        entry)."""
        pairs = [] if self.contact is None else self.contact.pairs
        return next((pair for pair in pairs if pair.index == index), None)

    def _travel(self, pair) -> float:
        """How far a rigid obstacle has moved along its motion (m)."""
        length = float(np.linalg.norm(pair.obstacle.motion))
        return pair.obstacle.motion_scale(float(self.load_factor.value)) * length

    def _contact_point(self, index: int) -> tuple[float, float]:
        """(displacement, force) of ``[[contact]]`` entry ``index``. A moving rigid obstacle:
        how far it has moved along its motion (m) and the contact force it exerts along that
        direction (N; positive when it pushes the body along its motion, as a punch does).
        Otherwise the loading's displacement (with ``kind = "none"``: the first moving
        obstacle's travel) and the entry's normal contact force."""
        pair = self._rigid_pair(index)
        if pair is not None and index in moving_contacts(self.scene):
            motion = pair.obstacle.motion
            force = self.contact.force_vectors()[self.contact.pairs.index(pair)]
            return self._travel(pair), float(force @ motion) / float(np.linalg.norm(motion))
        forces = self.contact.pair_forces() if pair is not None else self.pairing.pair_forces()
        return self._load_displacement(), forces[index]

    # --- the coupled displacement operator ---------------------------------------------------

    @property
    def has_contact(self) -> bool:
        """Whether the operator has contact terms (rigid obstacles or two bodies): then it
        is semismooth, and its Newton solves need the contact safeguards."""
        return self.contact is not None or self.pairing is not None

    def create_residual(self) -> PETSc.Vec:
        """A vector for :meth:`assemble_residual`."""
        return fem_petsc.create_vector(self.residual_form)

    def create_jacobian(self) -> PETSc.Mat:
        """A matrix for :meth:`assemble_jacobian`: the Jacobian form's pattern, or with a
        contact between two bodies the union of it and the coupling's."""
        A = fem_petsc.create_matrix(self.jacobian_form)
        # Assembled once, so that its pattern is used: assembling an empty preallocated
        # matrix (the facet terms alone, before the kept cell matrix is added) would drop it.
        fem_petsc.assemble_matrix(A, self.jacobian_form, bcs=self.bcs)
        A.assemble()
        if self.pairing is None:
            return A
        union = self.pairing.create_matrix(A)
        A.destroy()
        return union

    def assemble_residual(self, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """The displacement residual at ``x`` into ``b``: the bulk with the rigid contact
        and friction terms (one form), a two-body contact through ``(I - P)^T``, and the
        Dirichlet rows as ``x - g``. ``x`` becomes the problem's ``u``, and what depends on
        it follows: the master's displacement ``P u``, under a Newton scheme the damage,
        the contact's cell damage."""
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(compat.petsc_vec(self.u))
        compat.scatter_forward(self.u)
        if self.newton:
            self.update_damage()  # damage from the committed history and this iterate
        self._follow_state()
        with b.localForm() as b_local:
            b_local.set(0.0)
        fem_petsc.assemble_vector(b, self.residual_form)
        if self._off_dirichlet(x, b):
            compat.apply_lifting(b, [self.jacobian_form], [self.bcs], [x], -1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self.pairing is not None:
            self.pairing.add_residual(b)
        compat.set_bc(b, self.bcs, x, -1.0)

    def _off_dirichlet(self, x: PETSc.Vec, like: PETSc.Vec) -> bool:
        """Whether ``x`` differs from the Dirichlet values anywhere (collective). Where it
        does not, the lifting ``A (g - x)`` is exactly zero and is not assembled: it would
        assemble the Jacobian form over every cell (its coefficients packed) at each
        residual, and most Newton iterates meet the conditions exactly (every one after a
        step's first, and all of them under homogeneous conditions)."""
        if not self.bcs:
            return False
        if self._dirichlet_gap is None:
            self._dirichlet_gap = like.duplicate()
        gap = self._dirichlet_gap
        with gap.localForm() as local:
            local.set(0.0)
        compat.set_bc(gap, self.bcs, x, 1.0)  # g - x on the owned Dirichlet dofs
        return gap.norm(PETSc.NormType.NORM_INFINITY) > 0.0

    def assemble_jacobian(self, A: PETSc.Mat) -> None:
        """The Jacobian at the state last given to :meth:`assemble_residual` into ``A``
        (from :meth:`create_jacobian`)."""
        self.cell_jacobian.assemble(A, self.bcs)
        if self.pairing is not None:
            self.pairing.add_coupling(A)

    def num_dofs(self) -> int:
        """Global number of displacement dofs."""
        im = self.V.dofmap.index_map
        return im.size_global * self.V.dofmap.index_map_bs
