"""Differences between the DOLFINx versions we support (0.5.2 on Debian 12, 0.9 on Debian 13).

Every version-dependent call of the package goes through this module, so that a port
to a new DOLFINx touches one file.
"""

from __future__ import annotations

import numpy as np

import dolfinx
import dolfinx.fem.petsc as fem_petsc  # from 0.7 on, dolfinx.fem no longer imports it
import ufl
from dolfinx import fem
from dolfinx.io import gmshio

DOLFINX_VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
LEGACY = DOLFINX_VERSION < (0, 7)


def _shared_facet_partitioner():
    """0.5 ghosts the cells across partition facets by default; from 0.6 on create_mesh
    ghosts none unless told. Ours are ghosted on both, as the results were made."""
    if LEGACY:
        return {}
    from dolfinx.mesh import GhostMode, create_cell_partitioner  # pragma: no cover

    return {"partitioner": create_cell_partitioner(GhostMode.shared_facet)}  # pragma: no cover


def model_to_mesh(model, comm, rank: int, gdim: int):
    """(mesh, cell tags, facet tags) of the gmsh ``model`` that lives on ``rank``."""
    return gmshio.model_to_mesh(model, comm, rank, gdim=gdim, **_shared_facet_partitioner())


def create_mesh(comm, cells: np.ndarray, x: np.ndarray, domain):
    """A mesh from cells and node coordinates (given on one rank), ghosted as on 0.5."""
    from dolfinx import mesh as dmesh

    return dmesh.create_mesh(comm, cells, x, domain, **_shared_facet_partitioner())


def vector_space(mesh, degree: int = 1) -> fem.FunctionSpace:
    """Continuous Lagrange vector space of dimension gdim."""
    if LEGACY:
        return fem.VectorFunctionSpace(mesh, ("CG", degree))
    return fem.functionspace(mesh, ("Lagrange", degree, (mesh.geometry.dim,)))


def scalar_space(mesh, family: str = "CG", degree: int = 1) -> fem.FunctionSpace:
    """Scalar space; ``family`` is "CG" (continuous) or "DG" (discontinuous)."""
    if LEGACY:
        return fem.FunctionSpace(mesh, (family, degree))
    return fem.functionspace(mesh, ("Lagrange" if family == "CG" else "DG", degree))


def quadrature_space(mesh, degree: int) -> fem.FunctionSpace:
    """Scalar quadrature space on the default scheme of ``degree``."""
    if LEGACY:
        element = ufl.FiniteElement("Quadrature", mesh.ufl_cell(), degree, quad_scheme="default")
        return fem.FunctionSpace(mesh, element)
    import basix.ufl

    element = basix.ufl.quadrature_element(mesh.basix_cell(), value_shape=(), degree=degree)
    return fem.functionspace(mesh, element)


def quadrature_points(mesh, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference points and weights of the default quadrature scheme of ``degree``."""
    import basix

    return basix.make_quadrature(basix_cell(mesh), degree)


def basix_cell(mesh):
    """The basix cell type of ``mesh`` (one cell type per mesh)."""
    import basix

    return getattr(basix.CellType, mesh.topology.cell_name())


def petsc_vec(function: fem.Function):
    """The PETSc vector that wraps a function's degrees of freedom."""
    return function.vector if LEGACY else function.x.petsc_vec


def expression(ufl_expr, points: np.ndarray) -> fem.Expression:
    """Compile a UFL expression for evaluation at reference ``points``."""
    return fem.Expression(ufl_expr, points)


def evaluate(expr: fem.Expression, mesh, cells: np.ndarray) -> np.ndarray:
    """Evaluate ``expr`` on ``cells``; returns (num_cells, num_points * value_size)."""
    if LEGACY:
        return expr.eval(cells)
    return expr.eval(mesh, cells)  # pragma: no cover


def num_cells_with_ghosts(mesh) -> int:
    """Local plus ghost cells on this rank."""
    index_map = mesh.topology.index_map(mesh.topology.dim)
    return index_map.size_local + index_map.num_ghosts


def scatter_forward(function: fem.Function) -> None:
    """Update the ghost values of ``function`` from their owners."""
    function.x.scatter_forward()


def dofmap_array(space: fem.FunctionSpace) -> np.ndarray:
    """Dof (block) indices of each cell, (num_cells_with_ghosts, dofs_per_cell)."""
    dofmap = space.dofmap
    if LEGACY:
        return dofmap.list.array.reshape(-1, len(dofmap.cell_dofs(0)))
    return dofmap.list  # pragma: no cover - a 2-D array from 0.7 on


def apply_lifting(b, forms: list, bcs: list, x0: list, scale: float) -> None:
    """b -= scale * A (g - x0) on the rows of the Dirichlet conditions' columns."""
    if LEGACY:
        fem_petsc.apply_lifting(b, forms, bcs=bcs, x0=x0, scale=scale)
    else:  # pragma: no cover
        fem_petsc.apply_lifting(b, forms, bcs=bcs, x0=x0, alpha=scale)


def set_bc(b, bcs: list, x0=None, scale: float = 1.0) -> None:
    """b = scale * (g - x0) on the Dirichlet dofs."""
    if LEGACY:
        fem_petsc.set_bc(b, bcs, x0, scale)
    else:  # pragma: no cover
        fem_petsc.set_bc(b, bcs, x0, alpha=scale)


def snes_solve(snes, x) -> None:
    """``snes.solve(None, x)``, letting an exception raised in a callback through as itself.

    petsc4py from 3.20 on wraps it in a ``PETSc.Error`` whose cause it is; the solver's own
    failures (``StepFailure``) must reach the step controller unwrapped.
    """
    from petsc4py import PETSc

    try:
        snes.solve(None, x)
    except PETSc.Error as error:
        cause = error.__cause__
        if cause is not None and not isinstance(cause, PETSc.Error):
            raise cause from None
        raise


def input_node_indices(mesh) -> np.ndarray:
    """Index of each geometry node (owned and ghost) in the mesh as it was input."""
    return np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)


def original_cell_indices(mesh) -> np.ndarray:
    """Index of each cell (owned and ghost) in the mesh as it was input."""
    if LEGACY:
        return np.asarray(mesh.topology.original_cell_index, dtype=np.int64)
    # 0.9 keeps the attribute; 0.10 makes it a list with one array per cell type.
    original = mesh.topology.original_cell_index  # pragma: no cover
    if isinstance(original, list):  # pragma: no cover
        original = original[0]
    return np.asarray(original, dtype=np.int64)  # pragma: no cover


def geometry_dofmap(mesh) -> np.ndarray:
    """Geometry node indices of each cell, (num_cells_with_ghosts, nodes_per_cell)."""
    dofmap = mesh.geometry.dofmap
    if LEGACY:
        return dofmap.array.reshape(-1, len(dofmap.links(0)))
    return dofmap  # pragma: no cover


def cells_at_points(mesh, points: np.ndarray) -> np.ndarray:
    """Local cell containing each point (-1 where none on this rank); points (n, 3)."""
    from dolfinx import geometry

    if LEGACY:
        tree = geometry.BoundingBoxTree(mesh, mesh.topology.dim)
        candidates = geometry.compute_collisions(tree, points)
    else:  # pragma: no cover
        tree = geometry.bb_tree(mesh, mesh.topology.dim)
        candidates = geometry.compute_collisions_points(tree, points)
    colliding = geometry.compute_colliding_cells(mesh, candidates, points)
    cells = np.full(len(points), -1, dtype=np.int32)
    for i in range(len(points)):
        links = colliding.links(i)
        if len(links):
            cells[i] = links[0]
    return cells


def quadrature_tensor_space(mesh, degree: int, shape: tuple[int, int]) -> fem.FunctionSpace:
    """Tensor-valued quadrature space; values are stored point by point, components last."""
    if LEGACY:
        element = ufl.TensorElement("Quadrature", mesh.ufl_cell(), degree, shape=shape,
                                    quad_scheme="default")
        return fem.FunctionSpace(mesh, element)
    import basix.ufl  # pragma: no cover

    element = basix.ufl.quadrature_element(mesh.basix_cell(), value_shape=shape, degree=degree)
    return fem.functionspace(mesh, element)  # pragma: no cover
