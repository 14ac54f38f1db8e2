"""Nonlocal regularisation of the Mazars equivalent strain.

The local model evaluates the equivalent strain ``eps_eq`` at the quadrature points of a
Quadrature-space function (layout: local+ghost cell ``c``, point ``q`` -> ``c * nq + q``, points
in the order of :func:`contactdamage.compat.quadrature_points`). A regularisation replaces it
by an averaged ``eps_bar`` at the same points, in the same layout. Two models are offered:

* :class:`GradientSmoother` -- implicit gradient model (Peerlings et al. 1996): ``eps_bar`` in
  CG(degree) solves ``eps_bar - c * laplace(eps_bar) = eps_eq`` with ``grad(eps_bar).n = 0``.
* :class:`IntegralAverager` -- integral average (Pijaudier-Cabot & Bazant 1987) with a
  normalised, truncated Gaussian weight ``exp(-r**2 / (2 s**2))``, ``r <= cutoff * s``.

Meaning of ``length``
---------------------
``length`` (``l_c``) is the standard deviation ``s`` of the Gaussian weight of the integral
model, i.e. the RMS distance, per coordinate direction, over which strains are averaged. The
gradient model uses ``c = l_c**2 / 2`` (:func:`gradient_parameter`). Why: both kernels are
isotropic, so each is characterised to second order by its per-direction second moment ``m``
(``eps_bar = eps_eq + (m / 2) laplace(eps_eq) + ...`` for the integral model and
``eps_bar = eps_eq + c laplace(eps_eq) + ...`` for the gradient model). The Gaussian has
``m = s**2`` and the Green's function of ``1 - c laplace`` (Fourier symbol ``1 / (1 + c k**2)``)
has ``m = 2 c``, in every dimension; ``m = s**2`` gives ``c = s**2 / 2``. There is no dimension
dependence: the radial moment ``int r**2 w`` is ``d`` times ``m`` for both kernels alike. The
match is second-order only; the gradient kernel has heavier (exponential) tails, and its decay
length is ``sqrt(c) = l_c / sqrt(2)``. A weight written ``exp(-(2 r / l)**2)``, as is common in
the literature, corresponds to ``l_c = l / (2 sqrt(2))``.

Truncating the Gaussian at ``cutoff * s`` (default 3) and renormalising per point keeps uniform
fields exact but lowers the effective second moment to ``kappa * s**2`` with
``kappa = P(chi2_{d+2} <= cutoff**2) / P(chi2_d <= cutoff**2)`` (:func:`truncation_factor`):
0.949 in 2D for cutoff 3, 0.997 for cutoff 4. ``c`` is matched to the untruncated Gaussian
(no ``kappa``), so with cutoff 3 the integral model averages over a 2.6 % shorter effective
length (``sqrt(kappa)``); use ``cutoff=4`` when the two models must be compared closely,
3 keeps the weight matrix 1.8 times smaller.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.stats import chi2

from mpi4py import MPI

from petsc4py import PETSc

import ufl
from dolfinx import fem

from . import compat
from .gaussian_weights import DEFAULT_MEMORY_LIMIT, GaussianWeights

KINDS = ("local", "gradient", "integral")

#: PETSc options for large meshes: the operator is SPD (mass + c * stiffness), so CG + AMG.
GAMG_OPTIONS: dict = {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1.0e-12}

# Distinct options prefixes; a counter (not id()) so that every rank gets the same prefix.
_PREFIX_COUNTER = itertools.count()


def gradient_parameter(length: float) -> float:
    """Gradient parameter ``c`` (an area) of the implicit gradient model for ``length``.

    Args:
        length: The characteristic length ``l_c`` (standard deviation of the matching
            Gaussian weight of the integral model).

    Returns:
        ``c = l_c**2 / 2`` (see the module docstring for the second-moment argument).
    """
    return 0.5 * length**2


def truncation_factor(cutoff: float, dim: int) -> float:
    """Second-moment factor ``kappa`` of a Gaussian truncated at ``cutoff`` standard deviations.

    The per-direction second moment of ``exp(-r**2 / (2 s**2))`` restricted to
    ``r <= cutoff * s`` in ``dim`` dimensions is ``kappa * s**2``.

    Args:
        cutoff: Truncation radius in units of ``s``.
        dim: Space dimension.

    Returns:
        ``P(chi2_{dim+2} <= cutoff**2) / P(chi2_dim <= cutoff**2)``.
    """
    return float(chi2.cdf(cutoff**2, dim + 2) / chi2.cdf(cutoff**2, dim))


def _check_length(length: float) -> None:
    # ``not length > 0`` also rejects NaN.
    if not length > 0:
        raise ValueError(f"length: must be > 0 for a nonlocal model, got {length}")


def _quadrature_measure(mesh, quadrature_degree: int) -> ufl.Measure:
    # The metadata must match the Quadrature element, otherwise FFCx refuses the form.
    metadata = {"quadrature_degree": quadrature_degree, "quadrature_scheme": "default"}
    return ufl.dx(domain=mesh, metadata=metadata)


def _all_cells(mesh) -> np.ndarray:
    return np.arange(compat.num_cells_with_ghosts(mesh), dtype=np.int32)


def _default_solver_options(comm) -> dict:
    """Direct solver available in this PETSc build, else the iterative fallback."""
    lu = {"ksp_type": "preonly", "pc_type": "lu"}
    if PETSc.Sys.hasExternalPackage("mumps"):
        return {**lu, "pc_factor_mat_solver_type": "mumps"}
    if comm.size == 1:
        return {**lu, "pc_factor_mat_solver_type": "petsc"}
    if PETSc.Sys.hasExternalPackage("superlu_dist"):
        return {**lu, "pc_factor_mat_solver_type": "superlu_dist"}
    # PETSc's own LU is serial only; without a parallel direct solver use CG + AMG.
    return dict(GAMG_OPTIONS)


class GradientSmoother:
    """Implicit gradient regularisation: ``(M + c K) eps_bar = b(eps_eq)`` in CG(degree).

    The weak form is ``int eps_bar w + c grad(eps_bar).grad(w) dx = int eps_eq w dx`` for all
    ``w``; the natural boundary condition ``grad(eps_bar).n = 0`` holds on the boundary of
    each body. Bodies (disconnected mesh components) share no CG node, so ``M + c K`` is
    block diagonal over bodies and the smoothing never crosses a body boundary, even where
    bodies touch: no cell tags are needed.

    The operator is assembled and factorised once; each :meth:`smooth` assembles one
    right-hand side (with the source as a Quadrature coefficient) and does one solve.

    Attributes:
        c: Gradient parameter ``length**2 / 2``.
        V: The CG space of ``eps_bar``.
        field: The last computed ``eps_bar`` (CG function).
        ksp: The PETSc solver.
    """

    def __init__(
        self,
        mesh,
        length: float,
        quadrature_degree: int,
        degree: int = 1,
        petsc_options: dict | None = None,
    ) -> None:
        """Assemble the operator and set up (factorise) the solver.

        Args:
            mesh: The mesh (all bodies).
            length: Characteristic length ``l_c`` > 0.
            quadrature_degree: Degree of the Quadrature space holding ``eps_eq``.
            degree: Degree of the CG space of ``eps_bar``.
            petsc_options: PETSc options merged over the default (``preonly`` + LU with
                MUMPS); pass :data:`GAMG_OPTIONS` for CG + GAMG on large meshes.
        """
        _check_length(length)
        self.mesh = mesh
        self.length = float(length)
        self.c = gradient_parameter(self.length)
        self.quadrature_degree = quadrature_degree
        self.V = compat.scalar_space(mesh, "CG", degree)
        self.Q = compat.quadrature_space(mesh, quadrature_degree)
        self.field = fem.Function(self.V, name="eps_bar")
        # The RHS form is compiled once against this internal coefficient; sources are copied
        # into it, so any Quadrature function of the right degree can be passed to smooth().
        self._source = fem.Function(self.Q, name="eps_eq")

        u, w = ufl.TrialFunction(self.V), ufl.TestFunction(self.V)
        c = fem.Constant(mesh, PETSc.ScalarType(self.c))
        a = (u * w + c * ufl.inner(ufl.grad(u), ufl.grad(w))) * ufl.dx
        rhs = self._source * w * _quadrature_measure(mesh, quadrature_degree)
        self._a = fem.form(a)
        self._L = fem.form(rhs)
        self._A = fem.petsc.assemble_matrix(self._a)
        self._A.assemble()
        self._b = fem.petsc.create_vector(self._L)

        self.ksp = PETSc.KSP().create(mesh.comm)
        self.ksp.setOperators(self._A)
        prefix = f"contactdamage_gradient_{next(_PREFIX_COUNTER)}_"
        self.ksp.setOptionsPrefix(prefix)
        options = {**_default_solver_options(mesh.comm), **(petsc_options or {})}
        database = PETSc.Options()
        for key, value in options.items():
            database[prefix + key] = value
        self.ksp.setFromOptions()
        # Remove the entries so they do not leak into, or get reported by, other objects.
        for key in options:
            database.delValue(prefix + key)
        if self.ksp.getType() != PETSc.KSP.Type.PREONLY:
            # Successive strains differ little: the previous eps_bar is a good initial guess.
            self.ksp.setInitialGuessNonzero(True)
        # Factorise (or build the AMG hierarchy) now, once, instead of in the first solve.
        self.ksp.setUp()

        points, _ = compat.quadrature_points(mesh, quadrature_degree)
        self._field_at_points = compat.expression(self.field, points)

    def smooth(self, source: fem.Function) -> fem.Function:
        """Solve for ``eps_bar`` driven by ``source``.

        Args:
            source: ``eps_eq`` in the Quadrature space of ``quadrature_degree`` (only the
                values of owned cells are used).

        Returns:
            The CG function :attr:`field` (ghosts updated).
        """
        if source.x.array.shape != self._source.x.array.shape:
            raise ValueError(
                "source: expected a Quadrature function of degree "
                f"{self.quadrature_degree} with {self._source.x.array.size} local values, "
                f"got {source.x.array.size}"
            )
        self._source.x.array[:] = source.x.array
        with self._b.localForm() as local:
            local.set(0.0)
        fem.petsc.assemble_vector(self._b, self._L)
        self._b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        x = compat.petsc_vec(self.field)
        self.ksp.solve(self._b, x)
        reason = self.ksp.getConvergedReason()
        if reason < 0:
            raise RuntimeError(f"GradientSmoother: linear solve failed (KSP reason {reason})")
        compat.scatter_forward(self.field)
        return self.field

    def at_quadrature_points(self) -> np.ndarray:
        """:attr:`field` at the quadrature points of local+ghost cells, Quadrature layout."""
        values = compat.evaluate(self._field_at_points, self.mesh, _all_cells(self.mesh))
        return values.reshape(-1)

    def smooth_into(self, source: fem.Function, target: fem.Function) -> None:
        """Smooth ``source`` and write ``eps_bar`` at the quadrature points into ``target``.

        Args:
            source: ``eps_eq`` (Quadrature function).
            target: Quadrature function of the same space; ghosts are filled too.
        """
        self.smooth(source)
        target.x.array[:] = self.at_quadrature_points()

    def regularise(self, source: fem.Function, target: fem.Function) -> None:
        """Common interface of the regularisations: same as :meth:`smooth_into`."""
        self.smooth_into(source, target)

    def destroy(self) -> None:
        """Free the PETSc matrix, vector and solver now (collective)."""
        for obj in (self.ksp, self._A, self._b):
            obj.destroy()


class IntegralAverager:
    """Integral average with a normalised, truncated Gaussian weight, body by body.

    ``eps_bar_i = sum_j w_ij V_j eps_j / sum_j w_ij V_j`` over the quadrature points ``j``
    of the same body as ``i`` with ``|x_i - x_j| <= cutoff * s``, ``w_ij = exp(-r**2/(2 s**2))``
    and ``V_j`` the integration volume of point ``j`` (reference weight times ``|det J|``).
    Normalising each row makes uniform fields exact, boundaries included.

    Memory: at a fixed ``s`` the number of weights grows as the square of the point count.
    They are stored (one CSR matrix, 12 bytes a weight) while that fits in
    ``memory_limit``; beyond, each :meth:`average` evaluates them again tile by tile
    (:mod:`contactdamage.gaussian_weights`), in memory linear in the point count and 3 to 7
    times the time of the stored product.

    Parallel design: the coordinates, volumes and bodies of all owned points of all ranks
    are gathered once on every rank, and each rank holds the rows of its local+ghost points
    against that global set. Each :meth:`average` then gathers all owned values on every
    rank: O(total points) communication per call and O(total points) memory per rank. This
    is simple and fine for the 2D scenes of this project; a ghost-region exchange of the
    points within ``cutoff * s`` of the partition boundary is the scalable alternative.

    Attributes:
        length: ``s``.
        cutoff: Truncation radius in units of ``s``.
        num_nonzeros: Global number of weights (owned rows of all ranks).
        stored: The weights are held as a matrix (else evaluated in every average).
        matrix_bytes: What the stored weights take (or would take) on the rank that holds
            most.
        num_points: Global number of quadrature points.
        coordinates: Physical coordinates of the local+ghost points, shape (n, gdim).
        volumes: Integration volumes of the local+ghost points.
        bodies: Body id (tag value, 0 without tags) of the local+ghost points.
    """

    def __init__(
        self,
        mesh,
        cell_tags,
        length: float,
        quadrature_degree: int,
        cutoff: float = 3.0,
        memory_limit: float = DEFAULT_MEMORY_LIMIT,
    ) -> None:
        """Find the weights, and store them if they fit in ``memory_limit``.

        Args:
            mesh: The mesh (all bodies).
            cell_tags: Cell MeshTags with one value per body, every owned cell tagged; None
                means a single body.
            length: Gaussian standard deviation ``s`` > 0.
            quadrature_degree: Degree of the Quadrature space holding ``eps_eq``.
            cutoff: Weights vanish beyond ``cutoff * s``; must be > 0.
            memory_limit: GB per rank the stored weights may take (12 bytes a weight); when
                one rank's would take more, every rank evaluates them in each average.
        """
        _check_length(length)
        if not cutoff > 0:
            raise ValueError(f"cutoff: must be > 0, got {cutoff}")
        if not memory_limit >= 0:
            raise ValueError(f"memory_limit: must be >= 0, got {memory_limit}")
        self.mesh = mesh
        self.length = float(length)
        self.cutoff = float(cutoff)
        self.quadrature_degree = quadrature_degree
        comm = mesh.comm
        self.Q = compat.quadrature_space(mesh, quadrature_degree)
        points, weights = compat.quadrature_points(mesh, quadrature_degree)
        nq = weights.size
        cells = _all_cells(mesh)
        self._num_local = cells.size * nq
        self._num_owned = mesh.topology.index_map(mesh.topology.dim).size_local * nq

        gdim = mesh.geometry.dim
        x_expr = compat.expression(ufl.SpatialCoordinate(mesh), points)
        coords = compat.evaluate(x_expr, mesh, cells).reshape(-1, gdim)
        detj_expr = compat.expression(abs(ufl.JacobianDeterminant(mesh)), points)
        volumes = (compat.evaluate(detj_expr, mesh, cells) * weights).reshape(-1)
        bodies = self._point_bodies(cell_tags, nq)
        self.coordinates, self.volumes, self.bodies = coords, volumes, bodies

        # One gather of [x, V, body] of owned points; the global order is rank-major.
        counts = np.array(comm.allgather(self._num_owned), dtype=np.int64)
        self._counts = counts
        self._displs = np.concatenate(([0], np.cumsum(counts)[:-1]))
        self.num_points = int(counts.sum())
        owned = slice(0, self._num_owned)
        packed = np.column_stack((coords[owned], volumes[owned], bodies[owned]))
        everything = self._allgather(packed)
        global_coords = everything[:, :gdim]
        global_volumes = everything[:, gdim]
        global_bodies = everything[:, gdim + 1]

        self._weights = GaussianWeights(coords, bodies, global_coords, global_bodies,
                                        global_volumes, self.length, self.cutoff)
        self.num_nonzeros = int(comm.allreduce(int(self._weights.counts[owned].sum()),
                                               op=MPI.SUM))
        # Every rank takes the same choice, so that every rank's average costs alike.
        self.matrix_bytes = int(comm.allreduce(self._weights.matrix_bytes(), op=MPI.MAX))
        self.memory_limit = float(memory_limit)
        self.stored = self.matrix_bytes <= memory_limit * 1e9
        if self.stored:
            self._weights.store()
        self._gathered = np.empty(self.num_points)

    def describe(self) -> str:
        """One line for the console: the weights, and whether they are stored."""
        gb = self.matrix_bytes / 1e9
        if self.stored:
            return f"integral model: {self.num_nonzeros:.3g} weights, stored ({gb:.3g} GB a rank)"
        return (f"integral model: {self.num_nonzeros:.3g} weights, evaluated in every average "
                f"(stored they would take {gb:.3g} GB a rank, over model.integral_memory = "
                f"{self.memory_limit:g} GB)")

    def _point_bodies(self, cell_tags, nq: int) -> np.ndarray:
        """Body id of every local+ghost quadrature point."""
        mesh = self.mesh
        if cell_tags is None:
            return np.zeros(self._num_local)
        if cell_tags.dim != mesh.topology.dim:
            raise ValueError(
                f"cell_tags: expected dimension {mesh.topology.dim} tags, "
                f"got dimension {cell_tags.dim}"
            )
        num_owned_cells = self._num_owned // nq
        cell_body = np.full(num_owned_cells, np.nan)
        owned = cell_tags.indices < num_owned_cells
        cell_body[cell_tags.indices[owned]] = cell_tags.values[owned]
        missing = mesh.comm.allreduce(int(np.isnan(cell_body).sum()), op=MPI.SUM)
        if missing:
            raise ValueError(
                f"cell_tags: {missing} cells carry no tag; every cell must belong to a body"
            )
        # Tags of ghost cells may be absent; take them from the owners through the
        # Quadrature function's own ghost update.
        carrier = fem.Function(self.Q)
        carrier.x.array[: self._num_owned] = np.repeat(cell_body, nq)
        compat.scatter_forward(carrier)
        return carrier.x.array.copy()

    def _allgather(self, owned: np.ndarray) -> np.ndarray:
        owned = np.ascontiguousarray(owned, dtype=np.float64)
        comm = self.mesh.comm
        if comm.size == 1:
            return owned.copy()
        # Product of the trailing dimensions; also right for a rank without points.
        width = int(np.prod(owned.shape[1:]))
        out = np.empty((self.num_points,) + owned.shape[1:])
        comm.Allgatherv(owned, [out, (self._counts * width, self._displs * width), MPI.DOUBLE])
        return out

    def average(self, values: np.ndarray) -> np.ndarray:
        """Average point values.

        Args:
            values: ``eps_eq`` in the Quadrature layout; at least the owned entries (the
                first ones) are read.

        Returns:
            ``eps_bar`` for local+ghost points, Quadrature layout.
        """
        values = np.asarray(values, dtype=np.float64)
        if values.shape[0] < self._num_owned:
            raise ValueError(
                f"values: expected at least {self._num_owned} entries, got {values.shape[0]}"
            )
        comm = self.mesh.comm
        if comm.size == 1:
            gathered = values[: self._num_owned]
        else:
            gathered = self._gathered
            comm.Allgatherv(np.ascontiguousarray(values[: self._num_owned]),
                            [gathered, (self._counts, self._displs), MPI.DOUBLE])
        return self._weights.apply(gathered)

    def average_into(self, source: fem.Function, target: fem.Function) -> None:
        """Average ``source`` into ``target`` (Quadrature functions; ghosts filled too)."""
        target.x.array[:] = self.average(source.x.array)

    def regularise(self, source: fem.Function, target: fem.Function) -> None:
        """Common interface of the regularisations: same as :meth:`average_into`."""
        self.average_into(source, target)


def make_regularisation(
    kind: str,
    mesh,
    cell_tags,
    length: float,
    quadrature_degree: int,
    degree: int = 1,
    memory_limit: float = DEFAULT_MEMORY_LIMIT,
) -> GradientSmoother | IntegralAverager | None:
    """Build the regularisation named ``kind``.

    Args:
        kind: "local" (no regularisation), "gradient" or "integral".
        mesh: The mesh.
        cell_tags: Body tags (used by "integral" only; the gradient model needs none).
        length: Characteristic length (ignored for "local").
        quadrature_degree: Degree of the Quadrature space of ``eps_eq``.
        degree: CG degree of the gradient field.
        memory_limit: GB per rank the integral model's stored weights may take.

    Returns:
        None for "local", otherwise an object with ``regularise(source, target)``.

    Raises:
        ValueError: Unknown ``kind``, or ``length <= 0`` for a nonlocal kind.
    """
    if kind not in KINDS:
        raise ValueError(f"regularisation: unknown {kind!r}, expected one of {', '.join(KINDS)}")
    if kind == "local":
        return None
    _check_length(length)
    if kind == "gradient":
        return GradientSmoother(mesh, length, quadrature_degree, degree=degree)
    return IntegralAverager(mesh, cell_tags, length, quadrature_degree,
                            memory_limit=memory_limit)
