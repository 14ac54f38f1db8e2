"""Measures of mesh alignment for damage fields given as scattered points (x, y, D).

The thesis's mesh-alignment study (tables VI.3, VI.4) compares one scene on two triangle
meshes whose diagonals lean left or right: local damage bands follow the diagonals, the
nonlocal model weakens that. Its evidence is by eye; these functions put numbers on it:

- :func:`field_difference`: two fields sampled on a common regular grid, the max and L2
  of their difference (a left-mesh field against a right-mesh one, or against the mirror
  image of the other: the mirror of a left mesh is a right mesh, so for a symmetric scene
  ``D_left(x, y) = D_right(2a - x, y)`` if the mesh did not steer the damage).
- :func:`band_orientation`: the principal direction of the D-weighted second moment of the
  damaged points, and the ratio of the principal moments (elongation).
- :func:`main_band`: the connected zone above a threshold that holds the most damage, to
  measure the orientation of one band rather than of several zones together.
- :func:`asymmetry`: ``D(x, y) - D(2a - x, y)`` of one field about the vertical axis x = a.

The points are typically cell centroids with cell-mean damage: :func:`read_cell_field` gets
them from a results folder (``fields.xdmf`` and its ``fields/``), :func:`cell_field` from a live
:class:`contactdamage.problem.DamageProblem`. Everything except those readers is numpy and
scipy only, importable without DOLFINx.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay, cKDTree


@dataclass(frozen=True)
class Grid:
    """A regular grid over a rectangle and the mask of its nodes inside the sampled body.

    Attributes:
        x: Node abscissae, (nx,).
        y: Node ordinates, (ny,).
        inside: Nodes close enough to a sample point to count as inside, (ny, nx).
        weights: Trapezoidal area weights of the nodes (0 outside), (ny, nx).
    """

    x: np.ndarray
    y: np.ndarray
    inside: np.ndarray
    weights: np.ndarray

    @property
    def area(self) -> float:
        """Area covered by the inside nodes (trapezoidal rule)."""
        return float(self.weights.sum())


@dataclass(frozen=True)
class Difference:
    """Norms of a difference field on a grid.

    Attributes:
        max: Largest absolute difference at an inside node.
        l2: ``sqrt(∫ diff² dA)`` (trapezoidal rule over the inside nodes).
        rms: ``l2 / sqrt(area)``: the L2 norm relative to the area, in units of D.
        area: The area integrated over.
        mean_l2: L2 norm of the mean ``(a + b) / 2`` of the two fields compared, the scale
            of ``l2`` (:func:`field_difference` only; NaN otherwise): ``l2 / mean_l2`` is
            the relative difference, which compares models that damage more or less.
    """

    max: float
    l2: float
    rms: float
    area: float
    mean_l2: float = float("nan")


@dataclass(frozen=True)
class BandOrientation:
    """Principal axes of the weighted second moment of a damage band.

    Attributes:
        angle: Direction of the major axis in degrees, in [0, 180) from the +x axis.
        ratio: Major over minor principal moment (inf for points on a line): 1 for an
            isotropic spot, large for a long thin band.
        centroid: Weighted centroid (x, y).
        moments: Principal moments (major, minor), in m².
        count: Number of points above the threshold.
    """

    angle: float
    ratio: float
    centroid: np.ndarray
    moments: tuple[float, float]
    count: int


def _as_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] < 2:
        raise ValueError(f"expected points of shape (n, 2), got {points.shape}")
    return points[:, :2]


def _trapezoid_weights(t: np.ndarray) -> np.ndarray:
    w = np.zeros_like(t)
    dt = np.diff(t)
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def make_grid(bounds: tuple[float, float, float, float], n: int, *points: np.ndarray,
              reach: float | None = None) -> Grid:
    """A regular grid over ``bounds = (xmin, ymin, xmax, ymax)``, masked to the sampled body.

    A node is inside when a point of *every* given set is within ``reach`` of it (default
    twice the median nearest-neighbour distance of the first set): this drops the parts of
    the bounding box that no body covers (beside a narrower upper block, say), which a
    linear interpolant over the convex hull would fill in.

    Args:
        bounds: The rectangle.
        n: Nodes along the longer side; the other side gets as many as keep the spacing.
        points: Sample point sets, (n_i, 2) each.
        reach: Largest distance from a node to the nearest sample (m).
    """
    xmin, ymin, xmax, ymax = bounds
    h = max(xmax - xmin, ymax - ymin) / (n - 1)
    x = np.linspace(xmin, xmax, max(2, round((xmax - xmin) / h) + 1))
    y = np.linspace(ymin, ymax, max(2, round((ymax - ymin) / h) + 1))
    X, Y = np.meshgrid(x, y)
    nodes = np.column_stack([X.ravel(), Y.ravel()])
    inside = np.ones(len(nodes), dtype=bool)
    if points:
        if reach is None:
            first = _as_points(points[0])
            d, _ = cKDTree(first).query(first, k=2)
            reach = 2.0 * float(np.median(d[:, 1]))
        for p in points:
            d, _ = cKDTree(_as_points(p)).query(nodes)
            inside &= d <= reach
    inside = inside.reshape(X.shape)
    weights = np.outer(_trapezoid_weights(y), _trapezoid_weights(x)) * inside
    return Grid(x, y, inside, weights)


def sample(points: np.ndarray, values: np.ndarray, grid: Grid, method: str = "linear",
           mirror_about: float | None = None) -> np.ndarray:
    """Scattered values sampled at the grid nodes, (ny, nx); NaN outside the grid's mask.

    ``"linear"`` interpolates on the Delaunay triangulation of the points and falls back to
    the nearest point outside their convex hull (the band of nodes between the outer
    centroids and the boundary), and a node on a point takes its value; ``"nearest"`` takes
    the nearest point everywhere.

    Args:
        points: Sample points, (n, 2).
        values: Values at the points, (n,).
        grid: The grid.
        method: ``"linear"`` or ``"nearest"``.
        mirror_about: Sample ``D(2a - x, y)`` instead of ``D(x, y)``, with a = this.
    """
    points = _as_points(points)
    values = np.asarray(values, dtype=float).ravel()
    X, Y = np.meshgrid(grid.x, grid.y)
    if mirror_about is not None:
        X = 2.0 * mirror_about - X
    nodes = np.column_stack([X.ravel(), Y.ravel()])
    if method not in ("linear", "nearest"):
        raise ValueError(f"method must be 'linear' or 'nearest', got {method!r}")
    out = _linear(points, values, nodes) if method == "linear" else np.full(len(nodes), np.nan)
    # The nearest point where the interpolant has no value, and at a node on a point.
    distance, index = cKDTree(points).query(nodes)
    take = np.isnan(out) | (distance <= 1e-12 * float(np.ptp(points, axis=0).max()))
    out[take] = values[index[take]]
    out = out.reshape(X.shape)
    out[~grid.inside] = np.nan
    return out


def _linear(points: np.ndarray, values: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """The piecewise-linear interpolant of ``values`` on a Delaunay triangulation of
    ``points``, at ``nodes``; NaN outside the convex hull.

    Cell centroids of a structured mesh are co-circular four by four: their Delaunay
    triangulation is then decided by rounding, and qhull versions decide it differently (the
    L2 difference of the alignment study moved by 10 % between scipy 1.10 and 1.15). The
    triangles are therefore chosen on the points displaced by 1e-9 of their extent, by an
    amount that depends on the coordinates alone and is pseudo-random in direction: no four
    points stay on a circle, and every qhull finds the same triangles. The interpolation
    itself uses the points as given, so a linear field is reproduced exactly; in the slivers
    the displacement adds between collinear points on the hull, it is linear along the line
    through them. Nodes on the hull (outside the displaced one by up to 1e-9) are inside.
    """
    lo = points.min(axis=0)
    extent = float(np.ptp(points, axis=0).max()) or 1.0
    phase = np.sin(((points - lo) / extent) @ np.array([[12.9898, 39.346], [78.233, 11.135]]))
    phase *= 43758.5453
    tri = Delaunay(points + 1e-9 * extent * (phase - np.floor(phase) - 0.5))
    simplex = tri.find_simplex(nodes)
    outside = simplex < 0
    simplex[outside] = tri.find_simplex(nodes[outside], tol=1e-6)  # the hull, displaced
    out = np.full(len(nodes), np.nan)
    found = simplex >= 0
    s, x = simplex[found], nodes[found]
    corners = points[tri.simplices[s]]  # (m, 3, 2)
    edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=2)
    area = np.abs(np.linalg.det(edges))
    sliver = area <= 1e-6 * np.max(np.abs(edges), axis=(1, 2)) ** 2
    edges[sliver] = np.eye(2)
    lam = np.linalg.solve(edges, (x - corners[:, 0])[..., None])[..., 0]
    v = values[tri.simplices[s]]
    inner = v[:, 0] + lam[:, 0] * (v[:, 1] - v[:, 0]) + lam[:, 1] * (v[:, 2] - v[:, 0])
    inner[sliver] = _along_line(corners[sliver], v[sliver], x[sliver])
    out[found] = inner
    return out


def _along_line(corners: np.ndarray, values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation along three (nearly) collinear corners, (m, 3, 2), at
    the projections of ``x``, (m, 2), on their line."""
    c0 = corners[:, 0]
    d = corners[np.arange(len(corners)), np.argmax(
        np.linalg.norm(corners - c0[:, None], axis=2), axis=1)] - c0
    d /= np.maximum(np.einsum("mi,mi->m", d, d), np.finfo(float).tiny)[:, None]
    t = np.einsum("mki,mi->mk", corners - c0[:, None], d)
    tx = np.einsum("mi,mi->m", x - c0, d)
    order = np.argsort(t, axis=1)
    t, values = np.take_along_axis(t, order, 1), np.take_along_axis(values, order, 1)
    a = (tx > t[:, 1]).astype(int)  # the segment [t_a, t_a+1] the projection falls in
    rows = np.arange(len(t))
    ta, tb, va, vb = t[rows, a], t[rows, a + 1], values[rows, a], values[rows, a + 1]
    w = np.clip((tx - ta) / np.where(tb > ta, tb - ta, 1.0), 0.0, 1.0)
    return va + w * (vb - va)


def _norms(diff: np.ndarray, grid: Grid, mean: np.ndarray | None = None) -> Difference:
    diff = np.where(grid.inside, diff, 0.0)
    area = grid.area
    l2 = float(np.sqrt(np.sum(grid.weights * diff**2)))
    mean_l2 = (float(np.sqrt(np.sum(grid.weights * np.where(grid.inside, mean, 0.0)**2)))
               if mean is not None else float("nan"))
    return Difference(max=float(np.max(np.abs(diff), initial=0.0)), l2=l2,
                      rms=l2 / np.sqrt(area) if area > 0 else 0.0, area=area, mean_l2=mean_l2)


def _bounds(*points: np.ndarray) -> tuple[float, float, float, float]:
    allp = np.concatenate([_as_points(p) for p in points])
    return (*allp.min(axis=0), *allp.max(axis=0))


def field_difference(points_a: np.ndarray, values_a: np.ndarray, points_b: np.ndarray,
                     values_b: np.ndarray, n: int = 201, method: str = "linear",
                     bounds: tuple[float, float, float, float] | None = None,
                     mirror_b_about: float | None = None,
                     areas: np.ndarray | None = None) -> Difference:
    """The difference of two scattered fields on a common regular grid, or point by point.

    ``method = "matched"`` compares the values at coincident points (b's points, mirrored if
    asked, must coincide with a's to 1e-9 of the extent): a left mesh against the mirror
    image of a right mesh. Use it there rather than ``"linear"``: the centroids of a
    structured mesh are co-circular four by four, so their Delaunay triangulation is decided
    by rounding, and two copies of the same points (one mirrored) get different
    triangulations whose interpolants of rough cell data differ by up to the jump of D
    between neighbouring cells (0.49 measured on a local damage band, where the data
    differed by 3.5e-4).

    Args:
        points_a, values_a: The first field.
        points_b, values_b: The second field (on another mesh, say).
        n: Grid nodes along the longer side of the bounding box.
        method: ``"linear"``, ``"nearest"`` (see :func:`sample`) or ``"matched"``.
        bounds: The grid's rectangle (default: the bounding box of both point sets).
        mirror_b_about: Compare ``a(x, y)`` with ``b(2c - x, y)``, c = this (a left mesh
            against a right one of a symmetric scene).
        areas: ``"matched"`` only: a's cell areas, the weights of the L2 norm (default:
            the bounding box's area shared equally).

    Returns:
        Max, L2 and RMS (L2 over the square root of the area) of ``a - b``.

    Raises:
        ValueError: ``"matched"`` with point sets that do not coincide.
    """
    pb = _as_points(points_b)
    if mirror_b_about is not None:  # the mask must see b where it is sampled: mirrored
        pb = pb.copy()
        pb[:, 0] = 2.0 * mirror_b_about - pb[:, 0]
    if method == "matched":
        return _matched_difference(_as_points(points_a), np.asarray(values_a, dtype=float),
                                   pb, np.asarray(values_b, dtype=float), areas)
    grid = make_grid(bounds or _bounds(points_a, pb), n, points_a, pb)
    a = sample(points_a, values_a, grid, method)
    b = sample(points_b, values_b, grid, method, mirror_about=mirror_b_about)
    return _norms(a - b, grid, 0.5 * (a + b))


def _matched_difference(pa: np.ndarray, va: np.ndarray, pb: np.ndarray, vb: np.ndarray,
                        areas: np.ndarray | None) -> Difference:
    xmin, ymin, xmax, ymax = _bounds(pa, pb)
    tol = 1e-9 * np.hypot(xmax - xmin, ymax - ymin)
    distance, index = cKDTree(pb).query(pa)
    if len(pa) != len(pb) or np.max(distance, initial=0.0) > tol:
        raise ValueError("method 'matched' needs coincident point sets (largest distance "
                         f"{np.max(distance, initial=0.0):.3g}, {len(pa)} and {len(pb)} points)")
    diff = va.ravel() - vb.ravel()[index]
    w = (np.asarray(areas, dtype=float).ravel() if areas is not None
         else np.full(len(pa), (xmax - xmin) * (ymax - ymin) / len(pa)))
    area = float(w.sum())
    l2 = float(np.sqrt(np.sum(w * diff**2)))
    mean_l2 = float(np.sqrt(np.sum(w * (0.5 * (va.ravel() + vb.ravel()[index]))**2)))
    return Difference(max=float(np.max(np.abs(diff), initial=0.0)), l2=l2,
                      rms=l2 / np.sqrt(area) if area > 0 else 0.0, area=area, mean_l2=mean_l2)


def asymmetry(points: np.ndarray, values: np.ndarray, axis: float, n: int = 201,
              method: str = "linear") -> Difference:
    """Left-right asymmetry ``D(x, y) - D(2 axis - x, y)`` of one field.

    The grid covers the largest strip ``|x - axis| <= half`` of the points' bounding box,
    with nodes symmetric about the axis, so a mirrored node is a node.

    Args:
        points, values: The field.
        axis: Abscissa a of the vertical mirror axis x = a.
        n: Grid nodes along the longer side of the strip.
        method: ``"linear"`` or ``"nearest"``.
    """
    points = _as_points(points)
    xmin, ymin, xmax, ymax = _bounds(points)
    half = min(axis - xmin, xmax - axis)
    if half <= 0:
        raise ValueError(f"the axis x = {axis} is outside the points' range [{xmin}, {xmax}]")
    mirrored = points.copy()
    mirrored[:, 0] = 2.0 * axis - mirrored[:, 0]
    grid = make_grid((axis - half, ymin, axis + half, ymax), n, points, mirrored)
    x = grid.x
    if not np.allclose(x + x[::-1], 2.0 * axis, rtol=0.0, atol=1e-12 * max(half, 1.0)):
        raise AssertionError("grid not symmetric")  # pragma: no cover - by construction
    field = sample(points, values, grid, method)
    return _norms(field - field[:, ::-1], grid)


def band_orientation(points: np.ndarray, values: np.ndarray, threshold: float = 0.0,
                     areas: np.ndarray | None = None) -> BandOrientation:
    """Principal direction of the D-weighted second moment of the points with D > threshold.

    The weight of a point is ``D`` (times its cell's area when ``areas`` is given, which a
    mesh of uneven cells needs: the moment is then the integral of D over the band). The
    major axis of ``M = Σ w (x - c)(x - c)ᵀ / Σ w`` is the band's direction.

    Args:
        points: (n, 2).
        values: D at the points, (n,).
        threshold: Only points with D above it count.
        areas: Cell areas, (n,), or None for equal weights.

    Raises:
        ValueError: Fewer than 2 points are above the threshold.
    """
    points = _as_points(points)
    values = np.asarray(values, dtype=float).ravel()
    keep = values > threshold
    if np.count_nonzero(keep) < 2:
        raise ValueError(f"fewer than 2 points have D > {threshold}")
    w = values[keep] * (np.asarray(areas, dtype=float).ravel()[keep] if areas is not None
                        else 1.0)
    p = points[keep]
    c = (w[:, None] * p).sum(axis=0) / w.sum()
    r = p - c
    M = np.einsum("n,ni,nj->ij", w, r, r) / w.sum()
    eigenvalues, vectors = np.linalg.eigh(M)  # ascending
    major = vectors[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0]))) % 180.0
    minor_moment = float(eigenvalues[0])
    # Points on a line leave a minor moment of round-off, not of the band's width.
    ratio = (float(eigenvalues[1] / minor_moment) if minor_moment > 1e-12 * eigenvalues[1]
             else np.inf)
    return BandOrientation(angle=angle if angle < 180.0 - 1e-12 else 0.0, ratio=ratio,
                           centroid=c, moments=(float(eigenvalues[1]), minor_moment),
                           count=int(np.count_nonzero(keep)))


def main_band(points: np.ndarray, values: np.ndarray, threshold: float,
              areas: np.ndarray | None = None, reach: float | None = None) -> np.ndarray:
    """The points of the largest connected damaged zone (D > threshold).

    A field may have several damaged zones (under both corners of a block, say, or a
    one-cell spot); the second moment of all of them together measures how they are
    spread, not the direction of one band. Points above the threshold are linked when
    closer than ``reach``, and the cluster with the largest ``Σ D · area`` (the damage it
    holds) is kept.

    Args:
        points: (n, 2).
        values: D at the points, (n,).
        threshold: Only points with D above it belong to a zone.
        areas: Cell areas, (n,), or None for equal weights.
        reach: Largest distance between linked points (m); default twice the median
            distance to the third nearest point. Cell centroids: a triangle has three
            neighbours across its edges, and local damage on triangles often alternates
            from cell to cell, so a band's cells above the threshold touch only at
            vertices: the reach links cells one apart.

    Returns:
        A boolean mask over the points (all False if no point is above the threshold).
    """
    from scipy.sparse.csgraph import connected_components

    points = _as_points(points)
    values = np.asarray(values, dtype=float).ravel()
    w = values * (np.asarray(areas, dtype=float).ravel() if areas is not None else 1.0)
    if reach is None:
        d, _ = cKDTree(points).query(points, k=min(4, len(points)))
        reach = 2.0 * float(np.median(d[:, -1]))
    above = np.flatnonzero(values > threshold)
    mask = np.zeros(len(values), dtype=bool)
    if len(above) == 0:
        return mask
    tree = cKDTree(points[above])
    _, labels = connected_components(tree.sparse_distance_matrix(tree, reach), directed=False)
    held = np.bincount(labels, weights=w[above])
    mask[above[labels == np.argmax(held)]] = True
    return mask


def mirror(points: np.ndarray, axis: float) -> np.ndarray:
    """The points mirrored about the vertical axis x = axis."""
    out = _as_points(points).copy()
    out[:, 0] = 2.0 * axis - out[:, 0]
    return out


# --- cell fields from a results folder or a live problem ---------------------------------------


@dataclass(frozen=True)
class CellField:
    """Cell centroids, areas and one cell-mean field (DG0).

    Attributes:
        centroids: (n, 2).
        areas: Cell areas (m²), (n,).
        values: The field, (n,).
        time: Load factor of the step it was written at (NaN for a live problem).
        polygons: Corner coordinates of each cell in order around it, (n, corners, 2), for
            plotting (:func:`read_cell_field` only; None for a live problem).
    """

    centroids: np.ndarray
    areas: np.ndarray
    values: np.ndarray
    time: float
    polygons: np.ndarray | None = None


def _cell_geometry(x: np.ndarray, cells: np.ndarray,
                   tensor_product: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Centroids and areas of triangles or quadrilaterals.

    Quadrilateral vertices go around the cell (XDMF's order), or in DOLFINx's
    tensor-product order (0, 1, 3, 2 around) with ``tensor_product``.
    """
    p = x[cells][:, :, :2]
    if cells.shape[1] == 4 and tensor_product:
        p = p[:, [0, 1, 3, 2]]
    # Shoelace formula: area and area centroid of each polygon.
    q = np.roll(p, -1, axis=1)
    cross = p[:, :, 0] * q[:, :, 1] - q[:, :, 0] * p[:, :, 1]
    signed = 0.5 * cross.sum(axis=1)
    centroid = ((p + q) * cross[:, :, None]).sum(axis=1) / (6.0 * signed[:, None])
    return centroid, np.abs(signed)


def read_cell_field(folder: str | Path, name: str = "D", time: float | None = None) -> CellField:
    """A cell field of a results folder's ``fields.xdmf`` at one written step.

    ``output.py`` writes the cell means of D and the stresses as cell-centred XDMF
    attributes, in the order of the cells of the written topology (the whole mesh, also
    from a parallel run; :mod:`contactdamage.xdmf`). Reads with h5py; needs no DOLFINx.

    Args:
        folder: The results folder.
        name: The field (``D``, ``D_t``, ``sigma_yy``, ...).
        time: Load factor of the step; None: the last one written.

    Raises:
        KeyError: No such cell field, or no step at that load factor.
    """
    import h5py

    folder = Path(folder)
    root = ET.parse(folder / "fields.xdmf").getroot()
    steps = []  # (load factor, the step's grid, the field's data item)
    for grid in root.iterfind("Domain/Grid[@CollectionType='Temporal']/Grid"):
        for attribute in grid.iterfind("Attribute"):
            if attribute.get("Name") == name and attribute.get("Center") == "Cell":
                load = grid.find("Information[@Name='load_factor']")
                t = float(load.get("Value") if load is not None
                          else grid.find("Time").get("Value"))
                steps.append((t, grid, attribute.find("DataItem").text.strip()))
    if not steps:
        raise KeyError(f"no cell field {name!r} in {folder / 'fields.xdmf'}")
    if time is None:
        t, mesh, item = steps[-1]
    else:
        t, mesh, item = min(steps, key=lambda s: abs(s[0] - time))
        if abs(t - time) > 1e-9 * max(1.0, abs(time)):
            raise KeyError(f"no step of {name!r} at load factor {time} "
                           f"(written: {[s[0] for s in steps]})")
    topology_item = mesh.find("Topology/DataItem").text.strip()
    geometry_item = mesh.find("Geometry/DataItem").text.strip()

    def dataset(item: str) -> np.ndarray:
        file, path = item.split(":", 1)
        with h5py.File(folder / file, "r") as f:
            return np.asarray(f[path])

    cells = dataset(topology_item).astype(np.int64)
    x = dataset(geometry_item)
    centroids, areas = _cell_geometry(x, cells)
    values = dataset(item).reshape(-1)
    if len(values) != len(cells):
        raise KeyError(f"{name!r} has {len(values)} values for {len(cells)} cells")
    return CellField(centroids, areas, values, t, polygons=x[cells][:, :, :2])


def cell_field(problem, values: np.ndarray | None = None) -> CellField:
    """Centroids, areas and cell means of a quadrature field of a live problem, all ranks.

    Args:
        problem: A :class:`contactdamage.problem.DamageProblem`.
        values: Values at the quadrature points (default: the committed damage D).

    Returns:
        The owned cells of every rank, gathered on every rank.
    """
    from contactdamage import compat

    msh = problem.mesh
    owned = msh.topology.index_map(msh.topology.dim).size_local
    values = problem.state.committed.D if values is None else values
    weights = problem.qweights / problem.qweights.sum()
    means = (values.reshape(-1, problem.nq) @ weights)[:owned]
    ncorners = 4 if msh.topology.cell_name() == "quadrilateral" else 3
    cells = compat.geometry_dofmap(msh)[:owned, :ncorners]
    centroids, areas = _cell_geometry(msh.geometry.x, cells, tensor_product=True)
    comm = problem.comm
    gathered = [np.concatenate(comm.allgather(a)) for a in (centroids, areas, means)]
    return CellField(*gathered, time=float("nan"))
