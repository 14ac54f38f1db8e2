"""Rigid-body motions that nothing in a scene holds: found before a run, not after it.

A body that no support, imposed displacement, glued neighbour or contact holds has a
singular stiffness. MUMPS then solves quietly (a null pivot) and the run "converges" with a
force of 0, so the scene must be refused before it starts. Each body gets the rigid motions
of the plane (two translations, one rotation) or of space (three and three); everything
that can hold a body is a linear constraint on them, sampled at the nodes where it acts:

* a support or an imposed displacement: the fixed component of the motion at its nodes;
* two bodies sharing nodes (glued): the difference of their motions there;
* contact with a rigid obstacle: the motion along the obstacle's normal at the slave nodes,
  and with friction every component (a stuck node holds tangentially too);
* contact with another body: the relative motion along the pair's normal (all components
  with friction).

A motion is unheld when the Gram matrix of these rows has it in its null space. A contact
counts as holding whether its gap is open or not at the start: the check finds the scenes
held by nothing, not the ones held only once the load has closed a gap.

The linear algebra (:func:`rigid_motions`, :func:`free_motions`, :func:`describe`) is
dolfinx-free; :func:`check_problem` gathers the rows of a built problem.
"""

from __future__ import annotations

import numpy as np

from contactdamage.scene import COMPONENTS, SceneError

# Eigenvalues of the Gram matrix below this are free motions. Its entries are sums of
# squares of motions of size <= 1 at the constrained nodes (rotations scaled by the scene's
# size): a held motion moves at least one constrained node by about (mesh size / scene
# size), so its eigenvalue is at least that squared (1e-8 for 1e4 cells across); rounding
# leaves a free one at about 1e-16 times the number of rows.
FREE_TOLERANCE = 1e-11


def num_motions(gdim: int) -> int:
    """Rigid motions of one body: 3 in the plane, 6 in space."""
    return 3 if gdim == 2 else 6


def rigid_motions(x: np.ndarray, centre: np.ndarray, scale: float) -> np.ndarray:
    """The rigid motions of a body at points ``x``, (N, motions, gdim).

    Translations along each axis, then rotations about ``centre`` (about z in the plane;
    about x, y, z in space), divided by ``scale`` so that every motion moves the points of
    a body of that size by at most about 1.
    """
    n, gdim = x.shape
    d = (x - centre) / scale
    out = np.zeros((n, num_motions(gdim), gdim))
    out[:, :gdim, :] = np.eye(gdim)
    if gdim == 2:
        out[:, 2, 0], out[:, 2, 1] = -d[:, 1], d[:, 0]
    else:
        for k in range(3):  # omega = e_k: omega x d
            out[:, 3 + k, :] = np.cross(np.eye(3)[k], d)
    return out


def free_motions(gram: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) of the motions in the null space of a Gram matrix."""
    values, vectors = np.linalg.eigh(gram)
    # Rounding leaves a free motion's eigenvalue at about 1e-16 of the largest one.
    return vectors[:, values <= max(FREE_TOLERANCE, 1e-14 * float(values[-1]))]


def describe(motion: np.ndarray, centre: np.ndarray, scale: float) -> str:
    """One body's part of a free motion in words: a translation or a rotation about a point."""
    gdim = len(centre)
    t, w = motion[:gdim], motion[gdim:] / scale
    if np.linalg.norm(w) * scale <= 1e-6 * np.linalg.norm(motion):
        direction = t / np.linalg.norm(t)
        axis = [COMPONENTS[i] for i in range(gdim) if abs(direction[i]) > 1e-6]
        if len(axis) == 1:
            return f"a translation along {axis[0]}"
        return f"a translation along ({', '.join(f'{c:.3g}' for c in direction)})"
    if gdim == 2:
        # t + w (-(y - c_y), x - c_x) vanishes at the point p.
        p = centre + np.array([-t[1], t[0]]) / w[0]
        p[np.abs(p) < 1e-9 * scale] = 0.0  # rounding, not -1.1e-16
        return f"a rotation about ({p[0]:.4g}, {p[1]:.4g})"
    axis = w / np.linalg.norm(w)
    return f"a rotation about the axis ({', '.join(f'{c:.3g}' for c in axis)})"


def free_body_motion(free: np.ndarray, num_bodies: int, gdim: int) -> tuple[np.ndarray, np.ndarray]:
    """The bodies that a free motion moves and the motion of the first of them.

    The free motions span a space whose basis is arbitrary (rounding picks it), so the
    answer is chosen from it in a fixed order: a translation along an axis of one body
    alone (bodies and axes in order); a translation of every body that some free motion
    moves, together; otherwise the first free motion as it is (a rotation about a point).

    Args:
        free: Orthonormal free motions (columns), of size ``num_bodies * motions``.
        num_bodies: The number of bodies.
        gdim: The space dimension.

    Returns:
        The indices of the moved bodies and the first one's motion (motions,).
    """
    m = num_motions(gdim)

    def is_free(candidate: np.ndarray) -> bool:
        return np.linalg.norm(free.T @ candidate.ravel()) > 1 - 1e-8

    for body in range(num_bodies):
        for axis in range(gdim):
            candidate = np.zeros((num_bodies, m))
            candidate[body, axis] = 1.0
            if is_free(candidate):
                return np.array([body]), candidate[body]
    moved = np.flatnonzero(np.linalg.norm(free.reshape(num_bodies, m, -1), axis=(1, 2)) > 1e-3)
    for axis in range(gdim):
        candidate = np.zeros((num_bodies, m))
        candidate[moved, axis] = 1.0 / np.sqrt(len(moved))
        if is_free(candidate):
            return moved, candidate[moved[0]]
    first = free[:, 0].reshape(num_bodies, m)
    moved = np.flatnonzero(np.linalg.norm(first, axis=1) > 1e-3)
    return moved, first[moved[0]]


class _Motions:
    """The rigid motions of a built problem's bodies and the rows of what holds them.

    Collective. ``friction_holds=False`` counts a frictional contact as holding along its
    normal only: the motions free then and held otherwise are held by friction alone.
    """

    def __init__(self, problem, friction_holds: bool = True):
        from mpi4py import MPI

        from dolfinx import fem

        from contactdamage import compat

        msh, V, comm = problem.mesh, problem.V, problem.comm
        gdim, fdim = problem.gdim, msh.topology.dim - 1
        bs = V.dofmap.index_map_bs
        x = V.tabulate_dof_coordinates()[:, :gdim]
        lo = np.array([comm.allreduce(float(v), op=MPI.MIN)
                       for v in x.min(axis=0, initial=np.inf)])
        hi = np.array([comm.allreduce(float(v), op=MPI.MAX)
                       for v in x.max(axis=0, initial=-np.inf)])
        self.centre = 0.5 * (lo + hi)
        self.scale = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-300)
        m, nb = num_motions(gdim), len(problem.bodies)
        self.gdim, self.num_bodies = gdim, nb
        modes = rigid_motions(x, self.centre, self.scale)  # (nodes, m, gdim)
        self.modes = modes

        # Which bodies each node belongs to (a glued interface node: two of them).
        dofs = compat.dofmap_array(V)
        member = np.zeros((len(x), nb), dtype=bool)
        for k, body in enumerate(problem.bodies):
            member[dofs[body.cells].ravel(), k] = True
        self.member = member

        rows = []

        def axes(n: int) -> list[np.ndarray]:
            """Every component: what a frictional contact or a glued node holds, (n, gdim)."""
            return [np.broadcast_to(e, (n, gdim)) for e in np.eye(gdim)]

        def along(nodes: np.ndarray, directions: np.ndarray, weights: np.ndarray) -> None:
            """Rows ``sum_b weights[node, b] * directions . r_b`` at ``nodes``."""
            motion = np.einsum("nmg,ng->nm", modes[nodes], directions)
            rows.append((weights[:, :, None] * motion[:, None, :]).reshape(len(nodes), nb * m))

        def held(normal: np.ndarray, friction: float, n: int) -> list[np.ndarray]:
            """The directions a contact holds at ``n`` nodes."""
            if friction == 0 or not friction_holds:
                return [np.broadcast_to(normal, (n, gdim))]
            return axes(n)

        for bc in problem.bcs:
            indices = bc.dof_indices()[0]
            nodes, comps = indices // bs, indices % bs
            along(nodes, np.eye(gdim)[comps], member[nodes].astype(float))
        glued = np.flatnonzero(member.sum(axis=1) > 1)
        for k in range(nb):
            for j in range(k + 1, nb):
                both = glued[member[glued, k] & member[glued, j]]
                weights = np.zeros((len(both), nb))
                weights[:, k], weights[:, j] = 1.0, -1.0
                for direction in axes(len(both)):
                    along(both, direction, weights)
        contacts = [] if problem.contact is None else problem.contact.pairs
        for pair in contacts:
            nodes = fem.locate_dofs_topological(V, fdim, pair.facets)
            _, normal = pair.obstacle.distance(x[nodes], 0.0)
            for direction in held(normal, pair.spec.friction, len(nodes)):
                along(nodes, direction, member[nodes].astype(float))
        if problem.pairing is not None:
            boundaries, tags = problem.mesh_data.boundaries, problem.mesh_data.facet_tags
            for (_, spec), normal in zip(problem.pairing.entries, problem.pairing.normals,
                                         strict=True):
                slave = fem.locate_dofs_topological(V, fdim, tags.find(boundaries[spec.slave]))
                master = fem.locate_dofs_topological(V, fdim,
                                                     tags.find(boundaries[spec.master]))
                # The master body: every body with a node on the master group (on any rank).
                master_bodies = comm.allreduce(member[master].sum(axis=0), op=MPI.SUM) > 0
                weights = member[slave].astype(float) \
                    - master_bodies / max(1, master_bodies.sum())
                for direction in held(normal, spec.friction, len(slave)):
                    along(slave, direction, weights)

        local = np.vstack(rows) if rows else np.zeros((0, nb * m))
        self.gram = comm.allreduce(local.T @ local, op=MPI.SUM)

    def nodal(self, motion: np.ndarray) -> np.ndarray:
        """A motion of the bodies (``num_bodies * motions``,) at this rank's nodes, (N, gdim).

        A node of several bodies (glued) moves as their mean: a free motion moves them alike.
        """
        coefficients = motion.reshape(self.num_bodies, -1)
        per_body = np.einsum("nmg,bm->nbg", self.modes, coefficients)
        count = np.maximum(self.member.sum(axis=1), 1)[:, None]
        return np.einsum("nbg,nb->ng", per_body, self.member) / count


def canonical_basis(free: np.ndarray) -> np.ndarray:
    """A basis of the span of ``free`` (columns) in reduced row echelon form, as columns.

    The span of the free motions has an arbitrary basis (rounding picks it); this one is
    fixed by the span alone, and where single bodies' motions are free it is those motions
    (the eccentric blocks: the lower block's translation along x, the upper block's).
    """
    rows = free.T.copy()
    pivot_row = 0
    for col in range(rows.shape[1]):
        if pivot_row == len(rows):
            break
        best = pivot_row + int(np.argmax(np.abs(rows[pivot_row:, col])))
        if abs(rows[best, col]) <= 1e-8:
            continue
        rows[[pivot_row, best]] = rows[[best, pivot_row]]
        rows[pivot_row] /= rows[pivot_row, col]
        for r in range(len(rows)):
            if r != pivot_row:
                rows[r] -= rows[r, col] * rows[pivot_row]
        pivot_row += 1
    rows[np.abs(rows) < 1e-12] = 0.0
    return rows.T


def sliding_modes(problem) -> tuple[list[np.ndarray], float]:
    """The rigid motions that friction alone holds, at this rank's dofs (local and ghosts).

    Collective. Where every contact node of such a motion slips, the Coulomb tangent has no
    stiffness along it (a slipping node's traction mu p does not change with the slip) and
    the Jacobian is singular there: :class:`contactdamage.solver.SlidingModeSearch` finds
    these motions' amplitudes by a root search instead.

    Returns:
        The dof values of each motion (a basis in :func:`canonical_basis` form), in the
        layout of ``problem.u.x.array`` (empty when no contact has friction), and the size
        of the scene (its half diagonal, m).
    """
    if not any(c is not None and c.friction.active for c in (problem.contact, problem.pairing)):
        return [], 0.0
    held = _Motions(problem, friction_holds=False)
    basis = canonical_basis(free_motions(held.gram))
    return [held.nodal(basis[:, k]).ravel() for k in range(basis.shape[1])], held.scale


def check_problem(problem) -> None:
    """Refuse a problem whose bodies some rigid motion moves with nothing to hold it.

    Collective. Called once the supports, loading and contacts are built.

    Raises:
        SceneError: Naming the body and the motion (a translation along x, a rotation
            about a point) that nothing holds.
    """
    motions = _Motions(problem)
    free = free_motions(motions.gram)
    if free.shape[1] == 0:
        return
    moved, motion = free_body_motion(free, motions.num_bodies, motions.gdim)
    names = [problem.bodies[k].name for k in moved]
    # The same words on every rank: the Gram matrix is reduced.
    what = describe(motion, motions.centre, motions.scale)
    bodies = (f"body {names[0]!r}" if len(names) == 1 else
              "bodies " + ", ".join(repr(n) for n in names) + " together")
    raise SceneError("supports", f"nothing holds {bodies} against {what}: no support, "
                                 "imposed displacement or contact stops it (a frictionless "
                                 "contact holds along its normal only); add a support")
