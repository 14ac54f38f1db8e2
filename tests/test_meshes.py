"""Mesh files: ``contactdamage mesh`` writes a scene's mesh as .msh; read back with
``geometry.generator = "file"`` it is the same mesh and gives the same run."""

from pathlib import Path

import pytest
from conftest import stderr_once

from mpi4py import MPI

from contactdamage import cli
from contactdamage.geometry import build_mesh, write_msh
from contactdamage.run import run_scene
from contactdamage.scene import load_scene
from contactdamage.studies import friction_sweep
from contactdamage.studies.options import scene_overrides

MESHES = Path(__file__).parent.parent / "meshes"
# The friction sweep's quick mesh and steps (its scene, at the scene's own mu).
QUICK = scene_overrides(friction_sweep.QUICK) + ["output.fields=false", "output.plots=false"]


def _from_file(name: str, path: Path, overrides=()):
    return load_scene(name, [*overrides, 'geometry.generator="file"', f'geometry.path="{path}"'])


def test_a_written_mesh_runs_as_the_builtin_one(shared_tmp):
    scene = load_scene("eccentric_blocks", QUICK)
    path = shared_tmp / "eccentric.msh"
    if MPI.COMM_WORLD.rank == 0:
        write_msh(scene.geometry, path)
    MPI.COMM_WORLD.barrier()
    builtin = run_scene(scene, shared_tmp / "builtin", quiet=True)
    from_file = run_scene(_from_file("eccentric_blocks", path, QUICK), shared_tmp / "file",
                          quiet=True)
    assert from_file["num_cells"] == builtin["num_cells"]
    assert from_file["num_dofs"] == builtin["num_dofs"]
    # Same mesh, same equations: the runs agree to the solver's tolerances.
    for key in ("D_max", "sigma_yy_max_abs", "interface_force", "interface_stick_width"):
        assert from_file[key] == pytest.approx(builtin[key], rel=1e-6, abs=1e-12), key


# The gmsh that wrote meshes/*.msh (Debian 12's). Another gmsh meshes the same geometry a
# few cells differently (gmsh 4.13, Debian 13: 2812 and 3798 cells for 2810 and 3800).
MESHES_GMSH = "4.8.0"


@pytest.mark.parametrize("name", ["eccentric_blocks", "brazilian"])
def test_committed_meshes_match_their_scenes(name):
    """meshes/<name>.msh is the scene's own mesh (``contactdamage mesh <name>``): the same
    cells as the scene meshes today with the gmsh that wrote it, within 0.5 % with another
    (a stale file, for a mesh size changed by 1 %, differs by 2 %)."""
    import gmsh

    builtin = build_mesh(load_scene(name).geometry, MPI.COMM_WORLD)
    stored = build_mesh(_from_file(name, MESHES / f"{name}.msh").geometry, MPI.COMM_WORLD)
    for data in (builtin, stored):
        data.mesh.topology.create_connectivity(2, 0)
    cells = [MPI.COMM_WORLD.allreduce(d.mesh.topology.index_map(2).size_local, op=MPI.SUM)
             for d in (builtin, stored)]
    if gmsh.__version__ == MESHES_GMSH:
        assert cells[0] == cells[1]
    else:
        assert cells[0] == pytest.approx(cells[1], rel=5e-3)
    assert stored.bodies == builtin.bodies and stored.boundaries == builtin.boundaries


@pytest.mark.serial
def test_mesh_command_reports_bad_input(tmp_path, capsys):
    code = cli.main(["mesh", "eccentric_blocks", "--set", "geometry.mesh_size=-1",
                     "--out", str(tmp_path / "x.msh")])
    assert code == cli.EXIT_BAD_INPUT
    assert stderr_once(capsys).startswith("error: geometry.mesh_size: must be > 0")
    assert not (tmp_path / "x.msh").exists()
