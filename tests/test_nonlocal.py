"""Tests of the nonlocal regularisations (contactdamage.nonlocal_).

All tests run serially and under ``mpirun -n 2``; parallel results are compared with a
serial (COMM_SELF) computation of the same mesh inside the same test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, special
from scipy.spatial import cKDTree

from mpi4py import MPI

import ufl
from dolfinx import fem
from dolfinx import mesh as dmesh

from contactdamage import compat
from contactdamage.nonlocal_ import (
    GAMG_OPTIONS,
    GradientSmoother,
    IntegralAverager,
    gradient_parameter,
    make_regularisation,
    truncation_factor,
)

COMM = MPI.COMM_WORLD
TRI = dmesh.CellType.triangle
QUAD = dmesh.CellType.quadrilateral
INTERFACE = 2.0  # x of the contact line of the two-body mesh


# --------------------------------------------------------------------------- helpers
def _gmax(values) -> float:
    """Global max of |values| (0 for no entries): every rank asserts on the same number, so
    a failure fails all ranks together instead of leaving one waiting in a collective."""
    local = float(np.max(np.abs(np.asarray(values, dtype=float)), initial=0.0))
    return COMM.allreduce(local, op=MPI.MAX)


def _cells(mesh) -> np.ndarray:
    return np.arange(compat.num_cells_with_ghosts(mesh), dtype=np.int32)


def _at_points(mesh, qdeg: int, expr) -> np.ndarray:
    """UFL expression at the quadrature points of local+ghost cells (Quadrature layout)."""
    points, _ = compat.quadrature_points(mesh, qdeg)
    compiled = compat.expression(expr, points)
    return compat.evaluate(compiled, mesh, _cells(mesh)).reshape(-1)


def _quadrature_function(mesh, qdeg: int, expr) -> fem.Function:
    q = fem.Function(compat.quadrature_space(mesh, qdeg))
    q.x.array[:] = _at_points(mesh, qdeg, expr)
    return q


def _ones(mesh, qdeg: int) -> fem.Function:
    q = fem.Function(compat.quadrature_space(mesh, qdeg))
    q.x.array[:] = 1.0
    return q


def _coordinates(mesh, qdeg: int) -> np.ndarray:
    return _at_points(mesh, qdeg, ufl.SpatialCoordinate(mesh)).reshape(-1, mesh.geometry.dim)


def _num_owned_points(mesh, qdeg: int) -> int:
    nq = compat.quadrature_points(mesh, qdeg)[1].size
    return mesh.topology.index_map(mesh.topology.dim).size_local * nq


def _grid(x0: float, width: float, nx: int, ny: int, cell_type) -> tuple[np.ndarray, np.ndarray]:
    """Structured grid of [x0, x0 + width] x [0, 1]: node coordinates and cells."""
    gx, gy = np.meshgrid(np.linspace(x0, x0 + width, nx + 1), np.linspace(0.0, 1.0, ny + 1))
    nodes = np.column_stack((gx.ravel(), gy.ravel()))
    i, j = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny)))
    v00, v10 = j * (nx + 1) + i, j * (nx + 1) + i + 1
    v01, v11 = v00 + nx + 1, v10 + nx + 1
    if cell_type == TRI:
        cells = np.vstack((np.column_stack((v00, v10, v11)), np.column_stack((v00, v11, v01))))
    else:
        # DOLFINx quadrilateral vertex order is tensor-product: (0,0) (1,0) (0,1) (1,1).
        cells = np.column_stack((v00, v10, v01, v11))
    return nodes, cells


def _two_body_mesh(comm, n: int, cell_type):
    """Rectangles [0,2]x[0,1] (tag 1) and [2,3]x[0,1] (tag 2) touching along x = 2.

    The nodes on x = 2 are duplicated, so the bodies share no vertex: one mesh with two
    components, as in a contact problem. The bodies differ in size so that on 2 ranks the
    partitioner has to split body 1 (with equal bodies it hands one body to each rank, and
    nothing crosses a partition boundary).
    """
    template = dmesh.create_unit_square(MPI.COMM_SELF, 1, 1, cell_type)
    domain = ufl.Mesh(template.ufl_domain().ufl_coordinate_element())
    if comm.rank == 0:
        nodes_1, cells_1 = _grid(0.0, INTERFACE, 2 * n, n, cell_type)
        nodes_2, cells_2 = _grid(INTERFACE, 1.0, n, n, cell_type)
        x = np.vstack((nodes_1, nodes_2))
        cells = np.vstack((cells_1, cells_2 + nodes_1.shape[0])).astype(np.int64)
    else:
        x = np.zeros((0, 2))
        cells = np.zeros((0, 3 if cell_type == TRI else 4), dtype=np.int64)
    mesh = compat.create_mesh(comm, cells, x, domain)
    tdim = mesh.topology.dim
    left = dmesh.locate_entities(mesh, tdim, lambda p: p[0] <= INTERFACE + 1e-12)
    values = np.full(compat.num_cells_with_ghosts(mesh), 2, dtype=np.int32)
    values[left] = 1
    tags = dmesh.meshtags(mesh, tdim, _cells(mesh), values)
    return mesh, tags


def _rate(errors: list[float], sizes: list[int]) -> float:
    """Observed order between the last two meshes (h ~ 1 / N)."""
    return float(np.log(errors[-2] / errors[-1]) / np.log(sizes[-1] / sizes[-2]))


# --------------------------------------------------------------------------- layout
@pytest.mark.parametrize("cell_type", [TRI, QUAD])
def test_quadrature_layout_and_volumes(cell_type):
    """Points/volumes in the assumed layout integrate like FFCx does with the Quadrature space.

    A mismatch of point order or cell-major layout would put values at the wrong points,
    which a non-polynomial integrand detects.
    """
    qdeg = 2
    mesh = dmesh.create_rectangle(COMM, [[0.0, 0.0], [2.0, 1.0]], [6, 4], cell_type=cell_type)
    averager = IntegralAverager(mesh, None, 0.3, qdeg)
    x = ufl.SpatialCoordinate(mesh)
    q = _quadrature_function(mesh, qdeg, ufl.sin(3 * x[0]) * ufl.exp(x[1]))
    own = _num_owned_points(mesh, qdeg)
    ours = COMM.allreduce(float(np.dot(q.x.array[:own], averager.volumes[:own])), op=MPI.SUM)
    measure = ufl.dx(metadata={"quadrature_degree": qdeg, "quadrature_scheme": "default"})
    ffcx = COMM.allreduce(fem.assemble_scalar(fem.form(q * measure)), op=MPI.SUM)
    assert abs(ours - ffcx) < 1e-13
    assert abs(COMM.allreduce(averager.volumes[:own].sum(), op=MPI.SUM) - 2.0) < 1e-13
    assert _gmax(averager.coordinates - _coordinates(mesh, qdeg)) == 0.0


# --------------------------------------------------------------------------- gradient model
def test_gradient_parameter_convention():
    """c = l_c**2 / 2: the second moments of the two kernels match (module docstring)."""
    assert gradient_parameter(0.2) == pytest.approx(0.02, rel=1e-15)


@pytest.mark.parametrize("degree, orders", [(1, (2.0, 1.0)), (2, (3.0, 2.0))])
def test_gradient_manufactured_convergence(degree, orders):
    """eps_bar = cos(pi x) cos(pi y) has zero normal derivative on the unit square's boundary,
    so it solves the Neumann problem with source eps_bar (1 + 2 c pi^2).

    Lagrange FE theory gives L2 order degree+1 and H1 order degree; the RHS quadrature
    (degree 4) is exact for polynomials of degree 2*degree - 1 = 3, enough not to spoil
    them. The asserted bound, observed rate > order - 0.1 between N = 32 and 64, leaves room
    for the pre-asymptotic deviation (measured within 0.01 of the orders).
    """
    length, qdeg = 0.3, 4
    c = gradient_parameter(length)
    sizes = [8, 16, 32, 64]
    errors_l2, errors_h1 = [], []
    for n in sizes:
        mesh = dmesh.create_unit_square(COMM, n, n)
        x = ufl.SpatialCoordinate(mesh)
        exact = ufl.cos(ufl.pi * x[0]) * ufl.cos(ufl.pi * x[1])
        source = _quadrature_function(mesh, qdeg, exact * (1 + 2 * c * ufl.pi**2))
        smoother = GradientSmoother(mesh, length, qdeg, degree=degree)
        field = smoother.smooth(source)
        measure = ufl.dx(metadata={"quadrature_degree": 8})
        e = field - exact
        l2 = fem.assemble_scalar(fem.form(e**2 * measure))
        h1 = fem.assemble_scalar(fem.form(ufl.inner(ufl.grad(e), ufl.grad(e)) * measure))
        errors_l2.append(np.sqrt(COMM.allreduce(l2, op=MPI.SUM)))
        errors_h1.append(np.sqrt(COMM.allreduce(h1, op=MPI.SUM)))
    assert _rate(errors_l2, sizes) > orders[0] - 0.1, errors_l2
    assert _rate(errors_h1, sizes) > orders[1] - 0.1, errors_h1


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("cell_type", [TRI, QUAD])
def test_gradient_two_bodies_do_not_couple(cell_type, degree):
    """Touching bodies share no node: a unit source on body 1 leaves body 2 exactly at zero,
    and body 1 sees a uniform source, which the Neumann problem reproduces exactly."""
    qdeg = 2
    mesh, tags = _two_body_mesh(COMM, 6, cell_type)
    x = ufl.SpatialCoordinate(mesh)
    on_left = ufl.conditional(ufl.lt(x[0], INTERFACE), 1.0, 0.0)
    source = _quadrature_function(mesh, qdeg, on_left)
    target = fem.Function(source.function_space)
    smoother = GradientSmoother(mesh, 0.4, qdeg, degree=degree)
    smoother.regularise(source, target)
    left = _coordinates(mesh, qdeg)[:, 0] < INTERFACE
    assert _gmax(target.x.array[left] - 1.0) < 1e-12
    assert _gmax(target.x.array[~left]) < 1e-14
    # Nodal values too: 1 on body 1, 0 on body 2, either on the duplicated interface nodes.
    nodal = smoother.field.x.array
    dof_x = smoother.V.tabulate_dof_coordinates()[:, 0]
    assert _gmax(nodal[dof_x < INTERFACE - 1e-12] - 1.0) < 1e-12
    assert _gmax(nodal[dof_x > INTERFACE + 1e-12]) < 1e-14
    interface = np.abs(dof_x - INTERFACE) <= 1e-12
    assert _gmax(np.minimum(np.abs(nodal[interface]), np.abs(nodal[interface] - 1))) < 1e-12

    ones = _ones(mesh, qdeg)
    smoother.smooth_into(ones, target)
    assert _gmax(target.x.array - 1.0) < 1e-12


def test_gradient_constant_tetrahedra_and_gamg():
    """Uniform source reproduced on tets (3D), with the direct and the CG + GAMG solver."""
    qdeg = 2
    mesh = dmesh.create_unit_cube(COMM, 4, 4, 4)
    ones = _ones(mesh, qdeg)
    for options in (None, GAMG_OPTIONS):
        smoother = GradientSmoother(mesh, 0.25, qdeg, petsc_options=options)
        assert _gmax(smoother.smooth(ones).x.array - 1.0) < 1e-10
        assert _gmax(smoother.at_quadrature_points() - 1.0) < 1e-10


def test_gradient_rejects_wrong_source():
    mesh = dmesh.create_unit_square(COMM, 2, 2)
    smoother = GradientSmoother(mesh, 0.2, 2)
    with pytest.raises(ValueError, match="source: expected a Quadrature function of degree 2"):
        smoother.smooth(_ones(mesh, 1))


# --------------------------------------------------------------------------- integral model
@pytest.mark.parametrize("cell_type", [TRI, QUAD])
def test_integral_uniform_field_and_bodies(cell_type):
    """Row normalisation reproduces a uniform field everywhere, boundaries included; with tags
    a unit field on body 1 does not leak into the touching body 2 (but does without)."""
    qdeg = 2
    mesh, tags = _two_body_mesh(COMM, 8, cell_type)
    x = ufl.SpatialCoordinate(mesh)
    left = _coordinates(mesh, qdeg)[:, 0] < INTERFACE
    source = _quadrature_function(mesh, qdeg, ufl.conditional(ufl.lt(x[0], INTERFACE), 1.0, 0.0))
    target = fem.Function(source.function_space)

    averager = IntegralAverager(mesh, tags, 0.1, qdeg)
    assert _gmax(averager.average(np.ones_like(source.x.array)) - 1.0) < 1e-12
    averager.regularise(source, target)
    assert _gmax(target.x.array[left] - 1.0) < 1e-12
    assert _gmax(target.x.array[~left]) == 0.0
    assert _gmax((averager.bodies - 1.0) * (averager.bodies - 2.0)) == 0.0

    # Control: one body, so the average does cross the interface (cutoff radius 0.3).
    mixed = IntegralAverager(mesh, None, 0.1, qdeg).average(source.x.array)
    assert _gmax(mixed[~left]) > 0.1


def test_integral_uniform_tetrahedra():
    mesh = dmesh.create_unit_cube(COMM, 3, 3, 3)
    averager = IntegralAverager(mesh, None, 0.15, 2)
    size = compat.num_cells_with_ghosts(mesh) * compat.quadrature_points(mesh, 2)[1].size
    assert _gmax(averager.average(np.ones(size)) - 1.0) < 1e-12


def _strip_moment(y: float, s: float, radius: float, height: float) -> float:
    """Continuous per-point normalised second moment <xi_1^2> at height y of [0, L]x[0, H].

    Far (> radius) from the x-ends, the disc of radius ``radius`` around the point is cut
    only by y = 0 and y = H; for each xi_2 the xi_1 integral is over
    |xi_1| <= t = sqrt(radius^2 - xi_2^2), with
    int_{-t}^{t} e^{-u^2/2s^2} du = M0(t) = s sqrt(2 pi) erf(t / (s sqrt 2)) and
    int_{-t}^{t} u^2 e^{-u^2/2s^2} du = s^2 M0(t) - 2 s^2 t e^{-t^2/2s^2}.
    """

    def m0(t):
        return s * np.sqrt(2 * np.pi) * special.erf(t / (s * np.sqrt(2)))

    def m2(t):
        return s**2 * m0(t) - 2 * s**2 * t * np.exp(-(t**2) / (2 * s**2))

    def half_width(u):
        return np.sqrt(max(radius**2 - u**2, 0.0))

    lo, hi = max(-y, -radius), min(height - y, radius)
    weight = lambda u: np.exp(-(u**2) / (2 * s**2))  # noqa: E731
    options = {"epsabs": 1e-15, "epsrel": 1e-13}
    num = integrate.quad(lambda u: weight(u) * m2(half_width(u)), lo, hi, **options)[0]
    den = integrate.quad(lambda u: weight(u) * m0(half_width(u)), lo, hi, **options)[0]
    return num / den


def test_strip_moment_reference():
    """The reference reduces to the truncated-Gaussian closed form kappa s^2 in the interior
    and, by the xi_2 -> -xi_2 symmetry of a half disc, on the wall itself."""
    s = 0.1
    for cutoff in (3.0, 4.0):
        kappa = truncation_factor(cutoff, 2)
        assert _strip_moment(0.5, s, cutoff * s, 1.0) == pytest.approx(kappa * s**2, rel=1e-10)
        assert _strip_moment(0.0, s, cutoff * s, 1.0) == pytest.approx(kappa * s**2, rel=1e-10)
    # 2D: kappa = 1 - a e^-a / (1 - e^-a), a = cutoff^2 / 2.
    a = 4.5
    assert truncation_factor(3.0, 2) == pytest.approx(1 - a * np.exp(-a) / (1 - np.exp(-a)))


@pytest.mark.parametrize("cell_type", [TRI, QUAD])
def test_integral_gaussian_convolution_of_quadratic(cell_type):
    """Normalised average of f = (x - x0)^2 on a thin strip [0, 2] x [0, 4 s].

    Away (> R = cutoff s) from the x-ends the kernel is symmetric in xi_1, the odd term
    drops, and eps_bar = f + <xi_1^2>(y), with <xi_1^2> from the 1D integral above; every
    point is within R of a y-boundary, so the y-cut of the disc is exercised. A linear f is
    reproduced there for the same reason.

    Tolerance: the discrete sum integrates the kernel, which jumps by e^{-cutoff^2/2} at
    r = R, with a rule blind to that circle: an error O(e^{-cutoff^2/2} (R/s)^3 h/s) s^2,
    about 1e-2 s^2 as a worst case for cutoff 4, h = s/2; measured 4.9e-4 (tri) and 1.0e-3
    (quad) s^2 (cutoff 3 would measure 1e-2 to 2e-2 s^2, hence cutoff 4 here). The asserted
    2e-3 s^2 still detects a 0.1 % error in s, or a dropped truncation factor (2.7e-3 s^2).
    Linear profile: measured 4.9e-5 (tri) and 6.0e-5 (quad) s, asserted 2e-4 s.
    """
    s, cutoff, qdeg = 0.1, 4.0, 2
    length, height = 2.0, 4 * s
    h = s / 2
    mesh = dmesh.create_rectangle(
        COMM,
        [[0.0, 0.0], [length, height]],
        [round(length / h), round(height / h)],
        cell_type=cell_type,
    )
    averager = IntegralAverager(mesh, None, s, qdeg, cutoff=cutoff)
    xy = averager.coordinates
    radius = cutoff * s
    inside = (xy[:, 0] >= radius) & (xy[:, 0] <= length - radius)
    heights, which = np.unique(np.round(xy[inside, 1], 12), return_inverse=True)
    reference = np.array([_strip_moment(y, s, radius, height) for y in heights])[which]

    x0 = length / 2
    quadratic = (xy[:, 0] - x0) ** 2
    error = averager.average(quadratic)[inside] - quadratic[inside] - reference
    assert _gmax(error) < 2e-3 * s**2

    linear = xy[:, 0]
    error = averager.average(linear)[inside] - linear[inside]
    assert _gmax(error) < 2e-4 * s


@pytest.mark.parametrize("cell_type", [TRI, QUAD])
def test_integral_volume_weighting_on_graded_mesh(cell_type):
    """On a mesh graded in x (x -> 2 (x/2)^1.5, point density falling with x) a linear
    profile is still reproduced away from the x-ends, because each point is weighted by its
    integration volume: measured 8e-5 s (tri) / 5e-5 s (quad), asserted 3e-4 s. Weighting
    by point count instead biases towards the dense side by 9e-2 s."""
    s, cutoff, length = 0.1, 4.0, 2.0
    mesh = dmesh.create_rectangle(COMM, [[0.0, 0.0], [length, 4 * s]], [60, 8], cell_type=cell_type)
    x = mesh.geometry.x
    x[:, 0] = length * (x[:, 0] / length) ** 1.5
    averager = IntegralAverager(mesh, None, s, 2, cutoff=cutoff)
    xs = averager.coordinates[:, 0]
    inside = (xs >= cutoff * s) & (xs <= length - cutoff * s)
    assert _gmax(averager.average(xs)[inside] - xs[inside]) < 3e-4 * s


def _profile(mesh):
    x = ufl.SpatialCoordinate(mesh)
    return ufl.sin(7 * x[0]) + x[0] * ufl.cos(5 * x[1])


@pytest.mark.parametrize("memory_limit", [2.0, 0.0], ids=["stored", "on the fly"])
def test_integral_parallel_matches_serial(memory_limit):
    """Distributed result (owned and ghost points) equals a COMM_SELF computation of the
    same mesh point by point; ghost rows agree with their owners. With no memory for the
    weights, the average evaluated on the fly equals the stored one (round-off: the sums
    run in another order)."""
    qdeg, s = 2, 0.08
    mesh, tags = _two_body_mesh(COMM, 10, TRI)
    if COMM.size > 1:
        # Guard the test itself: the partition must cut a body for this to mean anything.
        ghosts = mesh.topology.index_map(mesh.topology.dim).num_ghosts
        assert COMM.allreduce(ghosts, op=MPI.SUM) > 0
    averager = IntegralAverager(mesh, tags, s, qdeg, memory_limit=memory_limit)
    assert averager.stored == (memory_limit > 0)
    expected_line = "stored (" if averager.stored else "evaluated in every average (stored they"
    assert expected_line in averager.describe()
    result = averager.average(_at_points(mesh, qdeg, _profile(mesh)))

    serial_mesh, serial_tags = _two_body_mesh(MPI.COMM_SELF, 10, TRI)
    serial = IntegralAverager(serial_mesh, serial_tags, s, qdeg)
    expected = serial.average(_at_points(serial_mesh, qdeg, _profile(serial_mesh)))

    distance, index = cKDTree(serial.coordinates).query(averager.coordinates)
    assert _gmax(distance) < 1e-12
    assert _gmax(result - expected[index]) < 1e-12
    assert averager.num_nonzeros == serial.num_nonzeros
    assert averager.num_points == serial.num_points

    owned = fem.Function(averager.Q)
    owned.x.array[:] = result
    compat.scatter_forward(owned)
    assert _gmax(owned.x.array - result) < 1e-13


def test_integral_rejects_bad_input():
    mesh = dmesh.create_unit_square(COMM, 2, 2)
    with pytest.raises(ValueError, match="cutoff: must be > 0"):
        IntegralAverager(mesh, None, 0.1, 2, cutoff=0.0)
    with pytest.raises(ValueError, match="memory_limit: must be >= 0"):
        IntegralAverager(mesh, None, 0.1, 2, memory_limit=-1.0)
    partial = dmesh.meshtags(mesh, 2, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32))
    with pytest.raises(ValueError, match="cells carry no tag"):
        IntegralAverager(mesh, partial, 0.1, 2)


# --------------------------------------------------------------------------- factory
def test_factory():
    mesh, tags = _two_body_mesh(COMM, 2, TRI)
    assert make_regularisation("local", mesh, tags, 0.0, 2) is None
    assert isinstance(make_regularisation("gradient", mesh, tags, 0.2, 2), GradientSmoother)
    assert isinstance(make_regularisation("integral", mesh, tags, 0.2, 2), IntegralAverager)
    message = "regularisation: unknown 'foo', expected one of local, gradient, integral"
    with pytest.raises(ValueError, match=message):
        make_regularisation("foo", mesh, tags, 0.2, 2)
    for kind in ("gradient", "integral"):
        for bad in (0.0, -1.0):
            with pytest.raises(
                ValueError, match=f"length: must be > 0 for a nonlocal model, got {bad}"
            ):
                make_regularisation(kind, mesh, tags, bad, 2)
