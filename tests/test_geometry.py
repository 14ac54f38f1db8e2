"""Structured triangle meshes with a chosen diagonal (``geometry.diagonal``).

The mesh-alignment study of the thesis (tables VI.3, VI.4) runs one scene on two triangle
meshes whose diagonals lean left or right. These tests check the meshes themselves (every
cell's hypotenuse leans the requested way, left and right have the same vertices and
groups) and that they are sound finite-element meshes: a homogeneous elastic block under
uniform compression, and two blocks in contact under a uniform pressure, give the exact
uniform stress on both orientations. The same tests run serially and under ``mpirun -n 2``.
"""

import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_twobody import PRESSURE
from test_twobody import scene as two_blocks_scene

from mpi4py import MPI

from dolfinx import fem

from contactdamage import compat
from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.scene import Geometry, SceneError, apply_overrides, scene_from_dict
from contactdamage.stepping import run_steps

COMM = MPI.COMM_WORLD
E, NU = 31.0e9, 0.2

# Geometries of both generators, both interfaces, and a narrower offset upper block
# (the lower block's top is then split in three curves).
CASES = {
    "block": dict(generator="block", mesh_size=0.1),
    "block_rectangular": dict(generator="block", width=1.0, height=0.4, mesh_size=0.1),
    "matched": dict(generator="two_blocks", mesh_size=0.1, upper_height=0.5),
    "nonmatching": dict(generator="two_blocks", mesh_size=0.1, upper_height=0.5,
                        interface="nonmatching"),
    "offset": dict(generator="two_blocks", mesh_size=0.1, upper_height=0.5, upper_width=0.5,
                   upper_offset=0.2, interface="nonmatching"),
    "divisions": dict(generator="two_blocks", mesh_size=0.1, upper_height=0.5,
                      interface="nonmatching", lower_divisions=7, upper_divisions=11),
}


def hypotenuse_slopes(mesh) -> np.ndarray:
    """Sign of the slope of every owned cell's longest edge (+1 leans right, -1 left)."""
    owned = mesh.topology.index_map(mesh.topology.dim).size_local
    x = mesh.geometry.x[:, :2]
    cells = compat.geometry_dofmap(mesh)[:owned, :3]
    p = x[cells]
    edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    longest = edges[np.arange(owned), np.linalg.norm(edges, axis=2).argmax(axis=1)]
    # The diagonal of a grid rectangle is strictly longer than its sides, and never axis-aligned.
    assert np.all(np.abs(longest[:, 0] * longest[:, 1]) > 1e-12)
    return np.sign(longest[:, 0] * longest[:, 1])


def slope_counts(mesh) -> tuple[int, int]:
    """Global numbers of cells leaning left and right."""
    s = hypotenuse_slopes(mesh)
    return (COMM.allreduce(int(np.sum(s < 0)), op=MPI.SUM),
            COMM.allreduce(int(np.sum(s > 0)), op=MPI.SUM))


@pytest.mark.parametrize("case", list(CASES))
def test_diagonals_lean_the_requested_way(case):
    left = build_mesh(Geometry(diagonal="left", **CASES[case]), COMM)
    right = build_mesh(Geometry(diagonal="right", **CASES[case]), COMM)
    alternate = build_mesh(Geometry(diagonal="alternate", **CASES[case]), COMM)
    n_left = slope_counts(left.mesh)
    n_right = slope_counts(right.mesh)
    n_alt = slope_counts(alternate.mesh)
    cells = left.mesh.topology.index_map(2).size_global
    assert n_left == (cells, 0)
    assert n_right == (0, cells)
    # Alternate: both directions, half each up to one row's worth of an odd grid.
    assert sum(n_alt) == cells and abs(n_alt[0] - n_alt[1]) <= 0.1 * cells
    for md in (right, alternate):  # same grid, only the diagonals differ
        assert (md.mesh.topology.index_map(0).size_global
                == left.mesh.topology.index_map(0).size_global)
        assert md.mesh.topology.index_map(2).size_global == cells


def test_grid_sizes_follow_the_divisions():
    """Block: round(width / mesh_size) x round(height / mesh_size) rectangles, 2 triangles each.
    Two blocks: the interface's divisions across each block, rows from the heights."""
    md = build_mesh(Geometry(diagonal="left", **CASES["block_rectangular"]), COMM)
    assert md.mesh.topology.index_map(0).size_global == 11 * 5
    assert md.mesh.topology.index_map(2).size_global == 2 * 10 * 4
    md = build_mesh(Geometry(diagonal="right", **CASES["divisions"]), COMM)
    # Lower block 7 x 10 rectangles, upper block 11 x 5.
    assert md.mesh.topology.index_map(0).size_global == 8 * 11 + 12 * 6
    assert md.mesh.topology.index_map(2).size_global == 2 * (7 * 10 + 11 * 5)


@pytest.mark.parametrize("case", list(CASES))
def test_physical_groups_are_those_of_the_unstructured_mesh(case):
    free = build_mesh(Geometry(**CASES[case]), COMM)
    for diagonal in ("left", "right"):
        md = build_mesh(Geometry(diagonal=diagonal, **CASES[case]), COMM)
        assert md.bodies == free.bodies
        assert md.boundaries == free.boundaries
        for name, tag in md.boundaries.items():
            assert COMM.allreduce(len(md.facet_tags.find(tag)), op=MPI.SUM) > 0, name
        for name, tag in md.bodies.items():
            assert COMM.allreduce(len(md.cell_tags.find(tag)), op=MPI.SUM) > 0, name


@pytest.mark.parametrize("overrides, message", [
    (['geometry.cell="quadrilateral"'], "geometry.diagonal: needs cell = 'triangle'"),
    (['geometry.diagonal="up"'], "geometry.diagonal: must be one of left, right, alternate"),
    (['geometry.generator="notched_bar"'], "geometry.diagonal: only the block and two_blocks"),
])
def test_bad_diagonal_is_a_scene_error(overrides, message):
    with pytest.raises(SceneError) as err:
        block_scene(["geometry.diagonal=\"left\""] + overrides)
    assert str(err.value).startswith(message)


# --- patch tests ----------------------------------------------------------------------------

STRAIN = -1.0e-4
BLOCK = f"""
name = "diagonal_patch"
[geometry]
generator = "block"
width = 1.0
height = 0.6
mesh_size = 0.1
[materials.block]
elastic = true
E = {E}
nu = {NU}
[[supports]]
group = "bottom"
fix = ["y"]
[[supports]]
point = [0.0, 0.0]
fix = ["x"]
[loading]
kind = "displacement"
group = "top"
component = "y"
value = {STRAIN * 0.6}
steps = 1
"""


def block_scene(overrides):
    return scene_from_dict(apply_overrides(tomllib.loads(BLOCK), list(overrides)))


def solve(scene):
    problem = DamageProblem(scene, build_mesh(scene.geometry, COMM, gdim=2))
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    assert result.converged, result.reason
    return problem


def cell_stresses(problem) -> np.ndarray:
    """(sigma_xx, sigma_yy, sigma_xy) of every owned cell (elastic bodies: D = 0)."""
    W = compat.scalar_space(problem.mesh, "DG", 0)
    params = next(iter(problem.scene.materials.values()))
    sigma = problem.effective_stress(problem.u, params)
    owned = W.dofmap.index_map.size_local
    out = []
    for i, j in ((0, 0), (1, 1), (0, 1)):
        f = fem.Function(W)
        f.interpolate(fem.Expression(sigma[i, j], W.element.interpolation_points()))
        out.append(f.x.array[:owned].copy())
    return np.column_stack(out)


def max_error(values: np.ndarray, exact: np.ndarray, scale: float) -> float:
    return COMM.allreduce(float(np.max(np.abs(values - exact), initial=0.0)) / scale,
                          op=MPI.MAX)


@pytest.mark.parametrize("diagonal", ["left", "right", "alternate"])
def test_uniform_compression_is_exact(diagonal):
    """Rollers below, imposed uniform shortening on top: sigma_yy = E eps, sigma_xx =
    sigma_xy = 0 (plane stress) in every cell, on either orientation, to 1e-10."""
    problem = solve(block_scene([f'geometry.diagonal="{diagonal}"']))
    sigma = cell_stresses(problem)
    exact = np.array([0.0, E * STRAIN, 0.0])
    assert max_error(sigma, exact, abs(E * STRAIN)) < 1e-10




@pytest.mark.parametrize("interface", ["matched", "nonmatching"])
def test_two_blocks_contact_patch_test_on_both_orientations(interface):
    """Two stacked blocks under a uniform pressure (penalty, mortar P): sigma_yy = -p in every
    cell, and the left and right meshes give the same stresses. Structured triangles have the
    same diameter on every slave facet, so the penalty is uniform, as the patch needs."""
    stresses = []
    for diagonal in ("left", "right"):
        scene = two_blocks_scene(['geometry.cell="triangle"', f'geometry.diagonal="{diagonal}"',
                                  f'geometry.interface="{interface}"'])
        problem = solve(scene)
        sigma = cell_stresses(problem)
        # Measured 5.2e-11 (matched) and 6e-14 (non-matching); tighter SNES tolerances do
        # not lower the matched value, so it is a rounding floor, not a solver residual.
        assert max_error(sigma, np.array([0.0, -PRESSURE, 0.0]), PRESSURE) < 2e-10
        assert problem.pairing.force() == pytest.approx(PRESSURE, rel=1e-10)
        stresses.append(COMM.allreduce(float(np.mean(sigma[:, 1])), op=MPI.SUM) / COMM.size)
    assert stresses[0] == pytest.approx(stresses[1], rel=1e-10)


def _mesh_arrays(data):
    """The local nodes, cells and tags of a mesh, to compare two builds of it."""
    topology = data.mesh.topology
    cells = topology.connectivity(topology.dim, 0).array
    return (data.mesh.geometry.x.copy(), cells.copy(), data.cell_tags.values.copy(),
            data.facet_tags.indices.copy(), data.facet_tags.values.copy())


def test_a_cached_mesh_is_the_built_one(tmp_path, monkeypatch):
    """The mesh cache (geometry.cache_path) gives back the mesh gmsh built, to the bit: the
    same nodes, cells and tags on every rank, the same physical names. The cache is written
    once, by rank 0; a damaged file in it is meshed again and replaced; ``off`` writes
    nothing."""
    from contactdamage import geometry

    folder = MPI.COMM_WORLD.bcast(str(tmp_path), root=0)
    monkeypatch.setenv("CONTACTDAMAGE_MESH_CACHE", folder)
    monkeypatch.setattr(geometry, "CACHE_MIN_NODES", 0)  # cache this small mesh too
    g = Geometry(generator="hertz", radius=0.1, fine_size=0.004, mesh_size=0.02)
    path = geometry.cache_path(g)
    assert path is not None and str(path).startswith(folder)
    built = build_mesh(g, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()
    assert path.is_file()
    assert built.cached is None
    cached = build_mesh(g, MPI.COMM_WORLD)
    assert cached.cached == path
    assert (cached.bodies, cached.boundaries) == (built.bodies, built.boundaries)
    for a, b in zip(_mesh_arrays(built), _mesh_arrays(cached), strict=True):
        assert np.array_equal(a, b)
    MPI.COMM_WORLD.barrier()
    if MPI.COMM_WORLD.rank == 0:
        path.write_bytes(b"not a mesh")
    MPI.COMM_WORLD.barrier()
    again = build_mesh(g, MPI.COMM_WORLD)
    assert again.cached is None  # meshed again
    for a, b in zip(_mesh_arrays(built), _mesh_arrays(again), strict=True):
        assert np.array_equal(a, b)
    MPI.COMM_WORLD.barrier()
    assert path.stat().st_size > 1000  # replaced by the mesh
    assert [p.name for p in Path(folder).iterdir()] == [path.name]
    monkeypatch.setenv("CONTACTDAMAGE_MESH_CACHE", "off")
    assert geometry.cache_path(g) is None
    assert geometry.cache_path(Geometry(generator="hertz", radius=0.1, fine_size=0.005,
                                        mesh_size=0.02)) is None
