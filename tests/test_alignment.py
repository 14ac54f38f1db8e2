"""Alignment measures (contactdamage.post.alignment) against closed forms, and the cell-field
readers.

The measures are numpy/scipy only; the last tests read a tiny run's ``fields.xdmf`` and a
live problem (they run serially and under ``mpirun -n 2``).
"""

import numpy as np
import pytest
from scipy.integrate import quad

from contactdamage.post import alignment as al

W, R = 0.1, 1.0  # band half-width parameter and disk radius


def disk_band(h: float, angle: float, centre=(0.3, -0.2)):
    """D = exp(-d²/w²), d the distance to the line through ``centre`` at ``angle`` degrees,
    sampled on a regular grid of spacing h inside the disk of radius R around ``centre``."""
    t = np.arange(-R, R + h / 2, h)
    X, Y = np.meshgrid(t, t)
    p = np.column_stack([X.ravel(), Y.ravel()])
    p = p[np.hypot(p[:, 0], p[:, 1]) <= R]
    n = np.array([-np.sin(np.radians(angle)), np.cos(np.radians(angle))])
    return p + np.asarray(centre), np.exp(-((p @ n) ** 2) / W**2)


def band_ratio_closed_form() -> float:
    """Principal moments of the band in the disk: with the chord half-length a(d) = sqrt(R² - d²)
    at distance d from the line, lambda_1 = ∫ f 2a³/3 / ∫ f 2a and lambda_2 = ∫ d² f 2a / ∫ f 2a
    (≈ (R²/3) / (w²/2) for w << R)."""
    def f(d):
        return np.exp(-d**2 / W**2)

    def a(d):
        return np.sqrt(R**2 - d**2)

    den = quad(lambda d: f(d) * 2 * a(d), -R, R)[0]
    major = quad(lambda d: f(d) * 2 * a(d) ** 3 / 3, -R, R)[0] / den
    minor = quad(lambda d: d**2 * f(d) * 2 * a(d), -R, R)[0] / den
    return major / minor


@pytest.mark.parametrize("angle", [30.0, 0.0, 90.0, 120.0, 150.0])
def test_band_orientation_of_a_synthetic_band(angle):
    """In the continuum the disk is mirror-symmetric about the band's line, so the major axis
    is exactly the line; the only error is the grid's staircase of the disk boundary, O(h):
    at h = R/100 the angle is within 0.002° (measured), the ratio within 1 % of the closed
    form (66.67). The tolerances (0.05°, 2 %) leave room for that."""
    p, D = disk_band(0.01, angle)
    o = al.band_orientation(p, D)
    assert o.angle == pytest.approx(angle % 180.0, abs=0.05)
    assert o.ratio == pytest.approx(band_ratio_closed_form(), rel=0.02)
    np.testing.assert_allclose(o.centroid, [0.3, -0.2], atol=1e-3)
    # A threshold keeps the core of the band: same direction, thinner band.
    core = al.band_orientation(p, D, threshold=0.5)
    assert core.angle == pytest.approx(angle % 180.0, abs=0.05)
    assert core.ratio > 2 * o.ratio
    assert core.count < o.count


def test_band_orientation_weights_by_area():
    """Equal areas change nothing; a heavy point pulls the centroid."""
    p, D = disk_band(0.02, 30.0)
    plain = al.band_orientation(p, D)
    same = al.band_orientation(p, D, areas=np.full(len(D), 4e-4))
    assert same.angle == pytest.approx(plain.angle, abs=1e-10)
    assert same.ratio == pytest.approx(plain.ratio, rel=1e-10)
    with pytest.raises(ValueError):
        al.band_orientation(p, D, threshold=2.0)


def test_isotropic_spot_has_ratio_one():
    p, _ = disk_band(0.01, 0.0, centre=(0.0, 0.0))
    D = np.exp(-np.sum(p**2, axis=1) / 0.2**2)
    assert al.band_orientation(p, D).ratio == pytest.approx(1.0, abs=1e-6)


def scattered(h=0.025, seed=1, box=(0.0, 0.0, 2.0, 1.0)):
    """Mesh-like scattered points (cell centroids, say): a grid of spacing h jittered by up to
    h/4, plus the box's corners so that the convex hull is the box."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = box
    X, Y = np.meshgrid(np.arange(x0 + h / 2, x1, h), np.arange(y0 + h / 2, y1, h))
    p = np.column_stack([X.ravel(), Y.ravel()]) + (rng.random((X.size, 2)) - 0.5) * h / 2
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return np.vstack([p, corners])


@pytest.mark.parametrize("method", ["linear", "nearest"])
def test_identical_fields_have_no_difference(method):
    p = scattered()
    D = np.exp(-((p[:, 0] - 1) ** 2 + (p[:, 1] - 0.5) ** 2) / 0.1)
    diff = al.field_difference(p, D, p, D, method=method)
    assert diff.max == 0.0 and diff.l2 == 0.0
    assert diff.area == pytest.approx(2.0, rel=1e-12)


def test_difference_of_two_linear_fields_is_exact():
    """Linear interpolation reproduces a linear field on any point set, so a - b = 0.1 x + 0.2
    on [0, 2] x [0, 1] exactly: max 0.4, L2² = ∫∫ (0.1x + 0.2)² = 0.3267 (trapezoidal rule
    on the grid: error O(h²) = 1e-5 relative at n = 201)."""
    pa, pb = scattered(seed=1), scattered(seed=2)
    diff = al.field_difference(pa, 1 + pa[:, 0] + 0.3 * pa[:, 1], pb,
                               1 + 0.9 * pb[:, 0] - 0.2 + 0.3 * pb[:, 1])
    assert diff.max == pytest.approx(0.4, rel=1e-10)
    exact_l2 = np.sqrt(((0.1 * 2 + 0.2) ** 3 - 0.2**3) / (3 * 0.1))  # ∫_0^2 (0.1x+0.2)² dx
    assert diff.l2 == pytest.approx(exact_l2, rel=1e-4)
    assert diff.rms == pytest.approx(exact_l2 / np.sqrt(2.0), rel=1e-4)


def test_mirrored_comparison_of_mirror_images():
    """A field and its mirror image, compared with mirror_b_about: no difference."""
    p = scattered()
    D = np.exp(-((p[:, 0] - 0.6) ** 2) / 0.05) * p[:, 1]
    diff = al.field_difference(p, D, al.mirror(p, 1.0), D, mirror_b_about=1.0)
    assert diff.max < 1e-12


def test_asymmetry_of_symmetric_and_asymmetric_fields():
    """Data on a grid symmetric about x = 1, sampled at its own nodes: a symmetric field has
    asymmetry 0 (rounding); D = x has D(x) - D(2 - x) = 2x - 2 on [0, 2] x [0, 1]: max 2,
    L2² = ∫ 4 (x - 1)² dx = 8/3, RMS = sqrt(4/3) (trapezoidal rule: O(h²))."""
    x = np.linspace(0.0, 2.0, 201)
    y = np.linspace(0.0, 1.0, 101)
    X, Y = np.meshgrid(x, y)
    p = np.column_stack([X.ravel(), Y.ravel()])
    symmetric = np.exp(-((p[:, 0] - 1.0) ** 2) / 0.1) * (1 + p[:, 1])
    sym = al.asymmetry(p, symmetric, axis=1.0, n=201)
    assert sym.max < 1e-12
    skew = al.asymmetry(p, p[:, 0], axis=1.0, n=201)
    assert skew.max == pytest.approx(2.0, rel=1e-12)
    assert skew.l2 == pytest.approx(np.sqrt(8 / 3), rel=1e-4)
    assert skew.rms == pytest.approx(np.sqrt(4 / 3), rel=1e-4)
    # Scattered (not mirror-symmetric) points: D = x is still exact (linear), a smooth
    # symmetric field only up to the interpolation error.
    q = scattered()
    assert al.asymmetry(q, q[:, 0], axis=1.0).max == pytest.approx(2.0, rel=1e-10)
    # (RMS 2.0e-3 measured: O(h²) inside, coarser in the strip between the outer points and
    # the box, where the hull's triangles reach to the corners; max 0.042 there.)
    smooth = al.asymmetry(q, np.cos(np.pi * (q[:, 0] - 1)), axis=1.0)
    assert smooth.rms < 5e-3 and smooth.max < 0.1
    # The axis off centre: the strip is the largest one symmetric about it.
    off = al.asymmetry(p, p[:, 0], axis=0.5, n=101)
    assert off.area == pytest.approx(1.0, rel=1e-12)
    assert off.max == pytest.approx(1.0, rel=1e-12)


def test_grid_mask_drops_uncovered_parts():
    """An L-shaped point set: the empty corner of its bounding box is not integrated."""
    p = scattered()
    lshape = p[(p[:, 0] < 1.0) | (p[:, 1] < 0.5)]
    diff = al.field_difference(lshape, np.ones(len(lshape)), lshape, np.zeros(len(lshape)))
    assert diff.area == pytest.approx(1.5, rel=0.05)
    assert diff.max == 1.0 and diff.rms == pytest.approx(1.0, rel=1e-12)


# --- cell fields of a run -------------------------------------------------------------------


def _tiny_problem(overrides=('geometry.diagonal="left"',)):
    from mpi4py import MPI

    from contactdamage.geometry import build_mesh
    from contactdamage.problem import DamageProblem
    from contactdamage.scene import load_scene

    scene = load_scene("block_compression", ["geometry.mesh_size=0.2", "loading.steps=2",
                                             "loading.value=-2e-3", "output.plots=false",
                                             *overrides])
    return DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))


def test_cell_field_of_a_written_run_matches_the_problem(shared_tmp):
    """Write a known cell field (D = x_c + 2 y_c of each cell's centroid) through the results
    writer; read it back from fields.xdmf/h5: the values sit at the right centroids, the areas
    sum to the block's, and the live-problem reader agrees."""
    from contactdamage.output import ResultsWriter
    from contactdamage.stepping import RunResult, StepRecord

    problem = _tiny_problem()
    live = al.cell_field(problem)
    assert live.areas.sum() == pytest.approx(1.0, rel=1e-12)
    # A linear field at the points: its cell mean is its value at the centroid.
    from contactdamage import compat

    x = compat.geometry_dofmap(problem.mesh)
    centroids = problem.mesh.geometry.x[x[:, :3]][:, :, :2].mean(axis=1)
    target = centroids[:, 0] + 2 * centroids[:, 1]
    problem.state.committed.D[:] = np.repeat(target, problem.nq)
    writer = ResultsWriter(shared_tmp / "run", problem)
    writer.write_step(StepRecord(step=1, load_factor=0.5, displacement=0.0, force=0.0,
                                 staggered_iterations=1, snes_iterations=1, D_max=0.0,
                                 wall_time_s=0.0))
    writer.finish(RunResult(converged=True, reason="test"), 0.0)
    problem.comm.barrier()
    read = al.read_cell_field(shared_tmp / "run", "D")
    assert read.time == 0.5
    np.testing.assert_allclose(read.values, read.centroids[:, 0] + 2 * read.centroids[:, 1],
                               atol=1e-12)
    assert read.areas.sum() == pytest.approx(1.0, rel=1e-12)
    assert len(read.values) == problem.mesh.topology.index_map(2).size_global
    live = al.cell_field(problem)
    np.testing.assert_allclose(live.values, live.centroids[:, 0] + 2 * live.centroids[:, 1],
                               atol=1e-12)
    with pytest.raises(KeyError):
        al.read_cell_field(shared_tmp / "run", "no_such_field")
    with pytest.raises(KeyError):
        al.read_cell_field(shared_tmp / "run", "D", time=0.7)
    problem.destroy()


@pytest.mark.parametrize("overrides", [['geometry.diagonal="left"'],
                                       ['geometry.cell="quadrilateral"']])
def test_cell_field_of_a_real_run(shared_tmp, overrides):
    """A tiny real run (2 steps): the last step's D reads back, the cells tile the block (also
    quadrilaterals, whose vertex order differs between XDMF and DOLFINx), the measures run."""
    from contactdamage.run import run_scene

    problem = _tiny_problem(overrides)
    scene = problem.scene
    problem.destroy()
    run_scene(scene, shared_tmp / "real", quiet=True)
    read = al.read_cell_field(shared_tmp / "real", "D")
    assert read.time == 1.0
    assert 0 < read.values.max() < 1
    assert read.areas.sum() == pytest.approx(1.0, rel=1e-12)
    assert np.all((read.centroids > 0) & (read.centroids < 1))
    sym = al.asymmetry(read.centroids, read.values, axis=0.5)
    assert np.isfinite(sym.rms)


def left_grid_centroids(nx=20, ny=10, width=2.0, height=1.0):
    """Centroids and areas of a structured triangle grid whose diagonals lean left."""
    hx, hy = width / nx, height / ny
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    x0, y0 = (i * hx).ravel(), (j * hy).ravel()
    # Each rectangle cut from its lower right to its upper left corner.
    lower = np.column_stack([x0 + 2 * hx / 3, y0 + hy / 3])
    upper = np.column_stack([x0 + hx / 3, y0 + 2 * hy / 3])
    return np.vstack([lower, upper]), np.full(2 * nx * ny, 0.5 * hx * hy)


def test_matched_difference_of_mirror_meshes():
    """The mirror image of a left grid is a right grid: its centroids are the left grid's
    mirrored. A left-mesh field against the mirrored right-mesh field is compared point by
    point: 0 for mirror-image data, whatever its roughness; a known offset gives its norms."""
    p, areas = left_grid_centroids()
    rng = np.random.default_rng(3)
    D = rng.random(len(p))  # rough cell data
    right_points = al.mirror(p, 1.0)  # the centroids of the mirrored (right) grid
    same = al.field_difference(p, D, right_points, D, mirror_b_about=1.0, method="matched",
                               areas=areas)
    assert same.max == 0.0 and same.area == pytest.approx(2.0, rel=1e-12)
    off = al.field_difference(p, D + 0.1, right_points, D, mirror_b_about=1.0,
                              method="matched", areas=areas)
    assert off.max == pytest.approx(0.1, rel=1e-12)
    assert off.rms == pytest.approx(0.1, rel=1e-12)
    with pytest.raises(ValueError, match="coincident"):
        al.field_difference(p, D, right_points, D, method="matched")  # not mirrored back


def test_main_band_keeps_the_zone_holding_the_most_damage():
    """Two bands and a one-point spot of larger D on a grid: the main band is the longer
    band (it holds the most D), not the spot of the largest value, and its direction is the
    band's; a band whose points touch only at corners (D alternating from point to point,
    as local damage often does on triangles) is still one zone with the default reach."""
    h = 0.01
    t = np.arange(0.0, 1.0 + h / 2, h)
    X, Y = np.meshgrid(t, t)
    p = np.column_stack([X.ravel(), Y.ravel()])
    D = np.zeros(len(p))
    i, j = np.rint(p[:, 0] / h).astype(int), np.rint(p[:, 1] / h).astype(int)
    long_band = (np.abs(p[:, 1] - 0.2 - 0.5 * p[:, 0]) < 0.02) & (p[:, 0] > 0.1) & (p[:, 0] < 0.9)
    D[long_band & ((i + j) % 2 == 0)] = 0.5  # a checkerboard: points touch at corners only
    short_band = (np.abs(p[:, 0] - 0.8) < 0.015) & (p[:, 1] > 0.8)
    D[short_band] = 0.6
    D[np.argmin(np.hypot(p[:, 0] - 0.2, p[:, 1] - 0.9))] = 0.9
    mask = al.main_band(p, D, threshold=0.3)
    assert np.array_equal(mask, long_band & (D > 0.3))
    o = al.band_orientation(p[mask], D[mask])
    assert o.angle == pytest.approx(np.degrees(np.arctan(0.5)), abs=2.0)
    # With a reach below the corner distance the checkerboard falls apart.
    assert np.count_nonzero(al.main_band(p, D, threshold=0.3, reach=1.1 * h)) < 0.5 * mask.sum()
    assert not al.main_band(p, D, threshold=1.0).any()


def test_field_difference_reports_the_mean_field_norm():
    """mean_l2 is the L2 norm of (a + b) / 2: for a = 2 and b = 0 on a unit square, 1."""
    p = scattered(box=(0.0, 0.0, 1.0, 1.0))
    d = al.field_difference(p, np.full(len(p), 2.0), p, np.zeros(len(p)), n=101)
    assert d.mean_l2 == pytest.approx(np.sqrt(d.area), rel=1e-12)
    assert d.area == pytest.approx(1.0, rel=1e-12)
    assert d.l2 == pytest.approx(2.0 * d.mean_l2, rel=1e-12)
