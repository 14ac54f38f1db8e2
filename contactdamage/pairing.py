"""Frictionless contact between two deformable bodies of one mesh: the transfer operator P.

The bodies are disconnected components of one mesh and share one vector CG space. A
``[[contact]]`` entry with ``master = "<facet group>"`` pairs the slave facets with the
master facets of another body through a sparse operator ``P`` from the master dofs to the
slave dofs (a PETSc AIJ matrix on the global dof numbering: rows are the slave dofs, owned
with them, columns the master dofs, wherever they live; every other row is empty). With
``u_m = P u`` held as a coefficient and ``d0 = X - P X`` the initial offset of the slave
nodes from their master points (``X`` the nodal coordinates; only its normal part is kept,
and below ``SNAP h = 1e-8 h`` that is rounding of coincident nodes, which gmsh places ~1e-11
apart, and is snapped to 0), the
slave side's contact residual is an ordinary UFL facet form

    r(u, u_m; v) = - int k <-g>_+ (nu . v) t ds_slave,   g = (d0 + u - u_m) . nu,

with ``nu`` the unit normal of the (straight) master line, pointing from the master into
the slave (``nu = -n`` on a flat slave, ``n`` the slave's outward normal), ``k = gamma E /
h`` of the slave cell, and ``g = 0`` counted as active. The
master receives the reaction through ``P^T``:

    R = R_bulk + (I - P)^T r,   J = J_bulk + (I - P)^T (dr/du + dr/du_m P).

Nitsche (``method = "nitsche"``, slave-sided: only the slave's stress ``sigma_n(w) = -nu .
sigma(w) n``, ``sigma = (1 - D_cell) C:eps``, enters; ``P_n = sigma_n(u) + k g``): the traction
``r = int [P_n]_- (nu . v) t ds`` goes through ``(I - P)^T`` as the penalty's does, and the
slave's own term ``r_s = int (theta / k) ([P_n]_- - sigma_n(u)) sigma_n(v) t ds`` (slave test
functions only: no interface traction) is added without ``P^T``:

    R = R_bulk + (I - P)^T r + r_s,   J = ... + dr_s/du + dr_s/du_m P.

:class:`TwoBodyContact` holds the forms, ``P`` and the two operations the displacement
solver calls (:meth:`TwoBodyContact.add_residual`, :meth:`TwoBodyContact.add_coupling`);
:meth:`TwoBodyContact.transfer` refreshes ``u_m`` after every change of ``u``.

Projections (``projection`` of the entry), 2D, P1. The master must be straight; the
interface is parametrised by the tangential coordinate ``s`` of the master's line, so a
slave node is paired with its orthogonal projection on it (small sliding). The slave may
be curved (a cylinder's arc on a flat block): ``d0`` is then its distance from the master
line, and the slave facets enter the mortar masses with their projected lengths:

* ``"mortar"`` (default): ``P = M_ss^-1 M_sm`` with the consistent slave-trace mass matrix
  ``M_ss`` and the mixed matrix ``M_sm = int phi_i psi_k ds`` integrated exactly (2 Gauss
  points on every intersection of a slave facet with a master facet). On a matched
  interface it is the identity map between coincident nodes. It passes the contact patch
  test on non-matching meshes: ``P^T`` of a uniform slave pressure is the consistent load
  ``int p psi_k`` on the master nodes.
* ``"lumped_mortar"``: the same with ``M_ss`` lumped (row sums): ``P`` has the sparsity of
  ``M_sm`` (a few master nodes per slave row). It reproduces constants but not linear
  fields at the ends of the interface, which the flat patch test does not see (the normal
  displacement there is uniform along the interface): it passes it as well.
* ``"nodal"``: ``P_ik = psi_k(s_i)``, the master's shape functions at the slave nodes
  (node-to-node through a KD-tree where the nodes coincide). Exact on a matched interface;
  on a non-matching one it transmits a uniform pressure as a non-uniform one (a few per
  cent off: the negative check of ``tests/test_twobody.py``).

Parallel: every rank gathers the interface facets (global dof numbers and coordinates of
their two nodes, for slave and master) with one ``allgather``: ``O(interface nodes)`` data,
and every rank computes the small dense ``n_slave x n_master`` projection (a dense solve
with ``M_ss``: ``O(n_s^2 n_m)`` flops, negligible next to the bulk for interfaces of up to
a few thousand nodes) and inserts the rows it owns. The consistent ``M_ss^-1`` makes the
mortar rows dense along the interface (``n_s x n_m`` non-zeros); a dual or lumped mortar
would be needed for very long interfaces.
"""

from __future__ import annotations

import types

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
import ufl
from dolfinx import fem

from contactdamage import compat, contact, friction
from contactdamage.scene import SceneError

SNAP = 1e-8  # offsets below SNAP * h are rounding: coincident nodes
GAUSS = np.array([-1.0, 1.0]) / np.sqrt(3.0)  # 2-point Gauss on [-1, 1], weights 1


# --- the interface as gathered segments ------------------------------------------------------


def _segments(V, facet_tags, tag: int) -> tuple[np.ndarray, np.ndarray]:
    """The facets of group ``tag`` on all ranks: global node (block) numbers and coordinates.

    Returns:
        ``nodes`` (F, 2) global block indices of the two end nodes of every facet, and
        ``x`` (F, 2, gdim) their coordinates; identical on every rank.
    """
    msh = V.mesh
    tdim, gdim = msh.topology.dim, msh.geometry.dim
    fdim = tdim - 1
    msh.topology.create_connectivity(fdim, 0)
    msh.topology.create_connectivity(tdim, 0)
    facets = facet_tags.find(tag)
    facets = facets[facets < msh.topology.index_map(fdim).size_local]
    c2v = msh.topology.connectivity(tdim, 0).array
    dofs = compat.dofmap_array(V).ravel()
    vertex_dof = np.full(msh.topology.index_map(0).size_local
                         + msh.topology.index_map(0).num_ghosts, -1, dtype=np.int64)
    vertex_dof[c2v] = dofs  # P1: the cell's dofs follow its vertices
    f2v = msh.topology.connectivity(fdim, 0)
    verts = np.array([f2v.links(f) for f in facets], dtype=np.int32).reshape(-1, 2)
    local = vertex_dof[verts]
    coords = V.tabulate_dof_coordinates()[:, :gdim][local]
    nodes = V.dofmap.index_map.local_to_global(local.ravel().astype(np.int32)).reshape(-1, 2)
    gathered = msh.comm.allgather((nodes, coords))
    return (np.concatenate([g[0] for g in gathered]).astype(np.int64),
            np.concatenate([g[1] for g in gathered]))


def _master_line(master_x: np.ndarray, key: str = "contact"):
    """The straight line of the master facets: a point on it and its unit tangent.

    Raises:
        SceneError: The master facets are not on one straight line (to 1e-9 of its length).
    """
    pts = master_x.reshape(-1, master_x.shape[-1])
    centre = pts.mean(axis=0)
    tangent = np.linalg.svd(pts - centre, full_matrices=False)[2][0]
    normal = np.array([-tangent[1], tangent[0]])
    s = (pts - centre) @ tangent
    if np.max(np.abs((pts - centre) @ normal)) > 1e-9 * np.ptp(s):
        raise SceneError(key, "the master group must be straight (a curved master is not "
                              "available; make the curved side the slave)")
    return centre, tangent


def _parametrise(slave_x: np.ndarray, master_x: np.ndarray, key: str = "contact"):
    """Tangential coordinate ``s`` of both sides along the master's line.

    A slave point is paired with its orthogonal projection on the master line (small
    sliding): the slave may be curved (a cylinder's arc on a flat block), the master not.
    """
    centre, tangent = _master_line(master_x, key)
    return (slave_x - centre) @ tangent, (master_x - centre) @ tangent


def _numbering(nodes: np.ndarray, s: np.ndarray):
    """Unique nodes of a side, the facets as local indices, and the nodes' coordinate s."""
    unique, inverse = np.unique(nodes.ravel(), return_inverse=True)
    s_node = np.empty(len(unique))
    s_node[inverse] = s.ravel()
    return unique, inverse.reshape(-1, 2), s_node


def projection_matrix(slave: tuple, master: tuple, kind: str, key: str = "contact"):
    """The dense node-level projection between the two sides of an interface.

    Args:
        slave: ``(nodes, x)`` of :func:`_segments` for the slave facets.
        master: The same for the master facets.
        kind: ``"mortar"``, ``"lumped_mortar"`` or ``"nodal"``.
        key: Scene key for error messages.

    Returns:
        ``(slave_nodes, master_nodes, P)``: global block numbers of the slave and master
        nodes and the (n_s, n_m) matrix of scalar weights.

    Raises:
        SceneError: The slave facets reach beyond the master's.
    """
    from scipy.spatial import cKDTree

    s_s, s_m = _parametrise(slave[1], master[1], key)
    snodes, sfac, ss = _numbering(slave[0], s_s)
    mnodes, mfac, sm = _numbering(master[0], s_m)
    h = float(np.min(np.abs(np.diff(s_m, axis=1))))
    tol = 1e-9 * (np.ptp(sm) + h)
    if ss.min() < sm.min() - tol or ss.max() > sm.max() + tol:
        raise SceneError(key, "the slave group reaches beyond the master group (the master "
                              "must cover the slave side)")
    a, b = np.sort(s_m, axis=1).T
    order = np.argsort(s_m, axis=1)
    m_lo = mfac[np.arange(len(mfac)), order[:, 0]]
    m_hi = mfac[np.arange(len(mfac)), order[:, 1]]
    P = np.zeros((len(snodes), len(mnodes)))
    if kind == "nodal":
        dist, nearest = cKDTree(sm[:, None]).query(ss[:, None])
        for i, si in enumerate(ss):
            if dist[i] < tol:  # coincident nodes: node-to-node
                P[i, nearest[i]] = 1.0
                continue
            f = int(np.flatnonzero((a - tol <= si) & (si <= b + tol))[0])
            w = (si - a[f]) / (b[f] - a[f])
            P[i, m_lo[f]] += 1.0 - w
            P[i, m_hi[f]] += w
        return snodes, mnodes, P
    M_ss = np.zeros((len(snodes), len(snodes)))
    M_sm = np.zeros((len(snodes), len(mnodes)))
    for (i, j), (si, sj) in zip(sfac, s_s, strict=True):
        length = abs(sj - si)
        M_ss[np.ix_([i, j], [i, j])] += length / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
        lo = np.maximum(min(si, sj), a)
        hi = np.minimum(max(si, sj), b)
        # Every overlap, however thin: nodes that coincide to rounding (1e-12 m on a gmsh
        # interface) leave slivers whose weights P needs to reproduce constants to
        # rounding; without them its rows fell short of 1 by 1e-9, which moved a touching
        # node 1e-10 m away and out of the first Jacobian's active set.
        for f in np.flatnonzero(hi > lo):
            q = 0.5 * (lo[f] + hi[f]) + 0.5 * (hi[f] - lo[f]) * GAUSS  # on the slave facet
            w = 0.5 * (hi[f] - lo[f])
            phi_j = (q - si) / (sj - si)
            psi_hi = (q - a[f]) / (b[f] - a[f])
            for row, phi in ((i, 1.0 - phi_j), (j, phi_j)):
                M_sm[row, m_lo[f]] += w * np.sum(phi * (1.0 - psi_hi))
                M_sm[row, m_hi[f]] += w * np.sum(phi * psi_hi)
    if kind == "lumped_mortar":  # row-sum M_ss: P keeps the sparsity of M_sm
        P = M_sm / M_ss.sum(axis=1)[:, None]
    else:
        P = np.linalg.solve(M_ss, M_sm)
    P[np.abs(P) < 1e-15 * np.abs(P).max()] = 0.0
    return snodes, mnodes, P


# --- the coupled contact terms ----------------------------------------------------------------


class TwoBodyContact(contact.FacetTerms):
    """The contact pairs of a problem whose master is a facet group of another body.

    Args:
        problem: The problem (mesh, space, displacement, materials, Dirichlet conditions).

    Raises:
        SceneError: A group is missing or empty, or the scene asks for what is not there yet
            (P2, 3D).
    """

    field_prefix = "interface"  # of the output fields (rigid obstacles: "contact")

    def __init__(self, problem):
        self.problem = problem
        msh = problem.mesh
        self.mesh, self.gdim = msh, msh.geometry.dim
        self.comm = problem.comm
        V = problem.V
        if problem.scene.model.degree != 1 or msh.geometry.dim != 2:
            raise SceneError("contact", "contact against a master body needs 2D and degree 1 "
                                        "(P2 and 3D are not available yet)")
        self.entries = [(i, c) for i, c in enumerate(problem.scene.contacts) if c.master]
        boundaries = problem.mesh_data.boundaries
        for i, c in self.entries:
            for name in ("slave", "master"):
                group = getattr(c, name)
                if group not in boundaries:
                    raise SceneError(f"contact[{i}].{name}", f"no such boundary group {group!r} "
                                     f"(groups: {', '.join(boundaries) or 'none'})")
        self.bs = V.dofmap.index_map_bs
        self.P = self._operator()
        self.u_m = fem.Function(V, name="master_displacement")  # u_m = P u
        self.offset = fem.Function(V, name="initial_offset")
        self._initial_offset()
        self._nodal = None
        self._forms()
        self._bc_rows = self._dirichlet_rows()
        self._kept: dict[str, PETSc.Mat] = {}  # the coupling's matrices, refilled per Jacobian
        self._free_rows = self.P.createVecLeft()  # the coupling's row scaling: 1, and 0 on
        self._free_rows.set(1.0)  # the Dirichlet rows
        self._free_rows.setValues(self._bc_rows, np.zeros(len(self._bc_rows)))
        self._free_rows.assemble()
        self._r = fem_petsc.create_vector(self.residual_form)
        self._tmp = self._r.duplicate()
        self._check_initial_overlap()

    def _initial_offset(self) -> None:
        """``offset = d0 nu``: the normal part of ``X - P X`` at the slave nodes, 0 elsewhere.

        Only the normal part enters the gap. The tangential part is not zero where P does
        not reproduce linear fields (the lumped mortar at the ends of an interface), and
        through a normal that is axis-aligned only to rounding it would add ~1e-22 m to the
        gap of a node that touches: that node would start inactive and a body held by the
        contact alone would float in the first Jacobian. ``|d0| < SNAP h`` is rounding of
        coincident nodes and is snapped to 0: a closed gap counts as active.
        """
        X = fem.Function(self.problem.V)
        X.interpolate(lambda x: x[: self.gdim])
        x_vec, d_vec = compat.petsc_vec(X), compat.petsc_vec(self.offset)
        self.P.mult(x_vec, d_vec)
        d_vec.aypx(-1.0, x_vec)
        start, end = self.problem.V.dofmap.index_map.local_range
        with d_vec.localForm() as d_local:
            d = d_local.array[: (end - start) * self.bs].reshape(-1, self.bs)
            normal_part = np.zeros_like(d)
            for (snodes, _, _), normal in zip(self.projections, self.normals, strict=True):
                owned = snodes[(snodes >= start) & (snodes < end)] - start
                d0 = d[owned] @ normal
                d0[np.abs(d0) < SNAP * self.h] = 0.0
                normal_part[owned] = d0[:, None] * normal
            d[:] = normal_part
        compat.scatter_forward(self.offset)

    # --- P ----------------------------------------------------------------------------------

    def _operator(self) -> PETSc.Mat:
        p = self.problem
        V, bs = p.V, self.bs
        imap = V.dofmap.index_map
        start, end = imap.local_range
        rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.projections = []
        self.normals = []  # the master lines' unit normals
        self.h = np.inf  # the shortest slave facet: the scale of the snapping tolerance
        for i, c in self.entries:
            key = f"contact[{i}]"
            sides = []
            for name in ("slave", "master"):
                tag = p.mesh_data.boundaries[getattr(c, name)]
                side = _segments(V, p.mesh_data.facet_tags, tag)
                if len(side[0]) == 0:
                    raise SceneError(f"{key}.{name}", f"boundary group {getattr(c, name)!r} "
                                                      "has no facets")
                sides.append(side)
            snodes, mnodes, weights = projection_matrix(*sides, c.projection, key)
            tangent = _master_line(sides[1][1], key)[1]
            self.normals.append(np.array([-tangent[1], tangent[0]]))  # oriented in _forms
            lengths = np.linalg.norm(np.diff(sides[0][1], axis=1), axis=-1)
            self.h = min(self.h, float(np.min(lengths)))
            self.projections.append((snodes, mnodes, weights))
            for node, row in zip(snodes, weights, strict=True):
                if start <= node < end:
                    nz = np.flatnonzero(row)
                    rows[int(node)] = (mnodes[nz], row[nz])
        n_local, n_global = imap.size_local * bs, imap.size_global * bs
        d_nnz = np.zeros(n_local, dtype=np.int32)
        o_nnz = np.zeros(n_local, dtype=np.int32)
        for node, (cols, _) in rows.items():
            diag = np.count_nonzero((cols >= start) & (cols < end))
            for comp in range(bs):
                d_nnz[(node - start) * bs + comp] = diag
                o_nnz[(node - start) * bs + comp] = len(cols) - diag
        P = PETSc.Mat().createAIJ(((n_local, n_global), (n_local, n_global)),
                                  nnz=(d_nnz, o_nnz), comm=self.comm)
        for node, (cols, values) in rows.items():
            for comp in range(bs):
                P.setValues(np.array([node * bs + comp], dtype=PETSc.IntType),
                            (cols * bs + comp).astype(PETSc.IntType), values)
        P.assemble()
        return P

    # --- forms ------------------------------------------------------------------------------

    def _forms(self) -> None:
        p = self.problem
        msh, V, t = p.mesh, p.V, p.thickness
        self._material_fields()  # E, Lame constants and the slave cells' damage (Nitsche)
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        n = ufl.FacetNormal(msh)
        self.metadata = {"quadrature_rule": "GLL", "quadrature_degree": 1}  # the facets' nodes
        ds = ufl.Measure("ds", domain=msh, subdomain_data=p.mesh_data.facet_tags,
                         metadata=self.metadata)
        # Friction: the slip is relative to the master's points, u_m = P u, since the last
        # converged step (u_m committed with u_n; see contactdamage.friction).
        self.friction = friction.Friction(self)
        self.u_m_committed = None
        if any(c.friction > 0 for _, c in self.entries):
            self.u_m_committed = fem.Function(V, name="master_displacement_committed")
            self.friction.references.append((self.u_m_committed, self.u_m))
        terms, slave_terms = [], []
        self.pairs = []
        for (i, c), normal in zip(self.entries, self.normals, strict=True):
            tag = p.mesh_data.boundaries[c.slave]
            dsi = ds(tag)
            # nu: the master's normal, pointing into the slave (against the slave's outward
            # normal n on average; nu = -n on a flat slave).
            nu = fem.Constant(msh, PETSc.ScalarType((0.0, 0.0)))
            nu.value[:] = normal
            facing = self.comm.allreduce(fem.assemble_scalar(fem.form(ufl.dot(n, nu) * dsi)),
                                         op=MPI.SUM)
            if facing > 0:
                nu.value[:] = -normal
            gap = ufl.dot(self.offset + p.u - self.u_m, nu)
            k = fem.Constant(msh, PETSc.ScalarType(c.gamma)) * self.E / ufl.CellDiameter(msh)
            pressure, trial, traction, own, theta = self.normal_term(c, gap, nu, k, n, v, dsi)
            terms.append(traction)  # through P^T
            if own is not None:  # the slave's own term: no interface traction, no P^T
                slave_terms.append(own)
            pair = types.SimpleNamespace(
                index=i, key=f"contact[{i}]", spec=c, tag=tag, ds=dsi,
                facets=p.mesh_data.facet_tags.find(tag), normal=nu, gap=gap, stiffness=k,
                pressure=pressure, trial_pressure=trial)
            if c.friction > 0:
                traction, own = self.friction.term(pair, nu, k, pressure, n, theta,
                                                   reference_step=self.u_m - self.u_m_committed)
                terms.append(traction)
                if c.method == "nitsche":
                    slave_terms.append(own)
            self.pairs.append(pair)
        self.friction.finalise()
        r = sum(terms[1:], terms[0])
        self.residual_form = fem.form(r)
        self.du_form = fem.form(ufl.derivative(r, p.u, du))
        self.dum_form = fem.form(ufl.derivative(r, self.u_m, du))
        self.slave_forms = None
        if slave_terms:
            r_s = sum(slave_terms[1:], slave_terms[0])
            self.slave_forms = (fem.form(r_s), fem.form(ufl.derivative(r_s, p.u, du)),
                                fem.form(ufl.derivative(r_s, self.u_m, du)))
        self._force_forms = [fem.form(q.pressure * t * q.ds) for q in self.pairs]

    def _check_initial_overlap(self) -> None:
        """No slave node may start inside the master body (beyond rounding)."""
        tol = self.overlap_tolerance()
        gap = self.nodal()["gap"]
        worst = self.comm.allreduce(float(np.min(gap, initial=np.inf)), op=MPI.MIN)
        if worst < -tol:
            names = " and ".join(f"{c.slave!r}/{c.master!r}" for _, c in self.entries)
            raise SceneError("contact", f"the bodies of {names} start overlapping by "
                                        f"{-worst:.3g} m (tolerance {tol:.1g} m)")

    def _dirichlet_rows(self) -> np.ndarray:
        """Global numbers of the owned Dirichlet dofs (their rows get no contact coupling)."""
        imap, bs = self.problem.V.dofmap.index_map, self.bs
        local = [bc.dof_indices()[0][: bc.dof_indices()[1]] for bc in self.problem.bcs]
        local = np.unique(np.concatenate(local)) if local else np.zeros(0, dtype=np.int32)
        blocks = imap.local_to_global((local // bs).astype(np.int32))
        return (blocks * bs + local % bs).astype(PETSc.IntType)

    # --- what the solver calls ----------------------------------------------------------------

    def transfer(self, u_vec: PETSc.Vec) -> None:
        """``u_m = P u`` (owned rows, then the ghosts)."""
        self.P.mult(u_vec, compat.petsc_vec(self.u_m))
        compat.scatter_forward(self.u_m)

    def _assemble(self, form) -> PETSc.Vec:
        r = self._r
        with r.localForm() as r_local:
            r_local.set(0.0)
        fem_petsc.assemble_vector(r, form)
        r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return r

    def add_traction(self, b: PETSc.Vec, form) -> None:
        """``b += (I - P)^T r`` for an interface term ``r`` (a form on slave test
        functions): the slave's part, and its reaction on the master's points."""
        r = self._assemble(form)
        self.P.multTranspose(r, self._tmp)
        b.axpy(1.0, r)
        b.axpy(-1.0, self._tmp)

    def add_residual(self, b: PETSc.Vec) -> None:
        """``b += (I - P)^T r + r_s`` (after the bulk's reverse scatter, before ``set_bc``).

        ``r`` is the interface traction, ``r_s`` Nitsche's slave-only term (if any).
        """
        self.add_traction(b, self.residual_form)
        if self.slave_forms is not None:
            b.axpy(1.0, self._assemble(self.slave_forms[0]))

    def _assembled(self, key: str, form) -> PETSc.Mat:
        """``form``'s matrix, assembled into the one kept under ``key`` (the form's pattern,
        fixed)."""
        A = self._kept.get(key)
        if A is None:
            A = self._kept[key] = fem_petsc.create_matrix(form)
        A.zeroEntries()
        fem_petsc.assemble_matrix(A, form)
        A.assemble()
        return A

    def _sum(self, key: str, terms: list[tuple[float, PETSc.Mat]]) -> PETSc.Mat:
        """``sum(a M for a, M in terms)`` into the matrix kept under ``key``, whose pattern is
        the union of the terms' (their patterns are fixed: found once, on the first call)."""
        S = self._kept.get(key)
        if S is None:
            (a, M), rest = terms[0], terms[1:]
            S = self._kept[key] = M.copy()
            S.scale(a)
            for a, M in rest:
                S.axpy(a, M, PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
            return S
        S.zeroEntries()
        for a, M in terms:
            S.axpy(a, M, PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        return S

    def _product(self, key: str, A: PETSc.Mat, B: PETSc.Mat, transpose: bool = False
                 ) -> PETSc.Mat:
        """``A B`` (``A^T B``) into the matrix kept under ``key``: the symbolic product is
        made once, on the first call."""
        C = self._kept.get(key)
        C = A.transposeMatMult(B, C) if transpose else A.matMult(B, C)
        self._kept[key] = C
        return C

    def _tangent(self, key: str, du_form, dum_form) -> PETSc.Mat:
        """``dr/du + dr/du_m P`` of one form pair (kept under ``key``)."""
        A_m = self._product(f"{key}_m P", self._assembled(f"{key}_m", dum_form), self.P)
        return self._sum(key, [(1.0, A_m), (1.0, self._assembled(f"{key}_u", du_form))])

    def coupling(self) -> PETSc.Mat:
        """``(I - P)^T (dr/du + dr/du_m P) + dr_s/du + dr_s/du_m P`` with the Dirichlet rows
        zeroed (kept: its pattern and those of its products are made once, at the first
        Jacobian; the caller must not destroy it).

        The columns of the Dirichlet dofs are kept: the bulk's lifting accounts for its own
        zeroed columns only, and a full column here is the exact Newton tangent. The rows
        are zeroed by a row scaling, which keeps their (explicit zero) entries: the pattern
        stays the same from one Jacobian to the next.
        """
        K = self._tangent("K", self.du_form, self.dum_form)
        terms = [(-1.0, self._product("P^T K", self.P, K, transpose=True)), (1.0, K)]
        if self.slave_forms is not None:
            terms.append((1.0, self._tangent("K_s", *self.slave_forms[1:])))
        C = self._sum("C", terms)
        C.diagonalScale(L=self._free_rows)
        return C

    def create_matrix(self, A_bulk: PETSc.Mat) -> PETSc.Mat:
        """A matrix with the union of the bulk's and the coupling's sparsity patterns.

        ``A_bulk`` must hold assembled values: assembling an empty preallocated matrix
        would drop its pattern.
        """
        J = A_bulk.copy()
        J.axpy(1.0, self.coupling(), PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        return J

    def add_coupling(self, J: PETSc.Mat) -> None:
        """``J += coupling``: ``J`` holds the bulk's Jacobian, in the pattern of
        :meth:`create_matrix`."""
        J.axpy(1.0, self.coupling(), PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)

    # --- sensors ----------------------------------------------------------------------------

    def pair_forces(self) -> dict[int, float]:
        """Each pair's normal contact force on its slave side (N), by its ``[[contact]]``
        index."""
        return {q.index: float(self.comm.allreduce(fem.assemble_scalar(f), op=MPI.SUM))
                for q, f in zip(self.pairs, self._force_forms, strict=True)}

    def force(self) -> float:
        """Normal contact force on the slave sides, all pairs (N)."""
        return sum(self.pair_forces().values())

    def commit(self) -> None:
        """A step converged: commit the friction history (``u_n`` and ``P u_n``)."""
        if self.friction.active:
            self.transfer(compat.petsc_vec(self.problem.u))
            self.friction.commit()

    def destroy(self) -> None:
        for obj in (self.P, self._r, self._tmp, self._free_rows, *self._kept.values()):
            obj.destroy()
