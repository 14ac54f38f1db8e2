"""Shared check of an assembled Jacobian against central differences of the residual."""

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc

from contactdamage import compat


def damage_and_direction(problem) -> fem.Function:
    """Give ``problem`` a smooth non-uniform damage and return a smooth direction field."""
    centres = compat.geometry_dofmap(problem.mesh)
    mid = problem.mesh.geometry.x[centres].mean(axis=1)
    problem.D.x.array[:] = np.repeat(0.3 + 0.2 * np.sin(7 * mid[:, 0]), problem.nq)
    problem.sync_coefficients()
    direction = fem.Function(problem.V)
    direction.interpolate(lambda x: np.vstack([np.cos(5 * x[0]) + x[1], np.sin(4 * x[0]) - 1]))
    return direction


def fd_step(problem, du) -> float:
    """Step 1e-7 on the scale of x + u, which the gap subtracts (see docs/contact.md)."""
    scale = problem.comm.allreduce(float(np.max(np.abs(problem.mesh.geometry.x))), op=MPI.MAX)
    return 1e-7 * scale / du.norm(PETSc.NormType.INFINITY)


def fd_jacobian_error(jacobian, du, r_plus, r_minus, eps: float) -> float:
    """|J du - (r(u + eps du) - r(u - eps du)) / (2 eps)| / |J du| (collective).

    Args:
        jacobian: Compiled Jacobian form, assembled at u.
        du: Direction (PETSc Vec).
        r_plus, r_minus: Residual vectors at u ± eps du.
        eps: Step.
    """
    A = fem_petsc.assemble_matrix(jacobian)
    A.assemble()
    j_du = A.createVecLeft()
    A.mult(du, j_du)
    fd = r_plus.copy()
    fd.axpy(-1.0, r_minus)
    fd.scale(1.0 / (2 * eps))
    fd.axpy(-1.0, j_du)
    error = fd.norm() / j_du.norm()
    for obj in (A, j_du, fd):
        obj.destroy()
    return error


def probed_fd_error(problem, residual_ufl, direction: fem.Function, probe):
    """The Jacobian of a residual against central differences, with a probe of the state.

    Assembles ``residual_ufl`` (a UFL form in ``problem.u``) at ``u ± eps du`` (``eps`` from
    :func:`fd_step`, ``du`` the ``direction``), evaluates ``probe()`` there and at ``u``
    (e.g. the active set, to check that no node crosses a kink within the step), restores
    ``u`` and compares the Jacobian assembled at ``u`` with the difference quotient.

    Returns:
        ``(error, (probe at u + eps du, probe at u - eps du, probe at u))``, the error as
        :func:`fd_jacobian_error`.
    """
    import ufl

    residual = fem.form(residual_ufl)
    jacobian = fem.form(ufl.derivative(residual_ufl, problem.u, ufl.TrialFunction(problem.V)))
    u_vec, du = compat.petsc_vec(problem.u), compat.petsc_vec(direction)
    u0 = u_vec.copy()
    eps = fd_step(problem, du)

    def at(shift):
        u0.copy(u_vec)
        u_vec.axpy(shift, du)
        compat.scatter_forward(problem.u)
        r = fem_petsc.assemble_vector(residual)
        r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return r, probe()

    r_plus, probe_plus = at(eps)
    r_minus, probe_minus = at(-eps)
    r_zero, probe_zero = at(0.0)
    error = fd_jacobian_error(jacobian, du, r_plus, r_minus, eps)
    for obj in (r_plus, r_minus, r_zero, u0):
        obj.destroy()
    return error, (probe_plus, probe_minus, probe_zero)
