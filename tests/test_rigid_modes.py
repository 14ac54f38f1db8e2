"""A scene held by nothing is refused before it runs, naming the body and the free motion.

The linear algebra is checked on constraints whose free motions are known by hand; the
scene checks on built-in scenes with a support or the friction taken away, where the motion
left free is obvious (a block on rollers slides along x; a block pinned at one corner under
a pressure turns about that corner; the upper eccentric block slides on a frictionless
interface). The same tests run under ``mpirun -n 2``: the rows are gathered by a reduction.
"""

import tomllib

import numpy as np
import pytest

from mpi4py import MPI

from contactdamage import cli
from contactdamage.rigid_modes import describe, free_body_motion, free_motions, rigid_motions
from contactdamage.run import check_scene
from contactdamage.scene import SceneError, load_scene, scene_from_dict

BLOCK = """
name = "held"
[geometry]
generator = "block"
mesh_size = 0.25
[materials.block]
preset = "compression"
{supports}
[loading]
kind = "{kind}"
group = "top"
component = "y"
value = {value}
steps = 2
"""
ROLLERS = '[[supports]]\ngroup = "bottom"\nfix = ["y"]\n'
CORNER_X = '[[supports]]\npoint = [0.0, 0.0]\nfix = ["x"]\n'
CORNER_XY = '[[supports]]\npoint = [0.0, 0.0]\nfix = ["x", "y"]\n'


def block(supports: str, kind: str = "displacement", value: float = -1e-4):
    return scene_from_dict(tomllib.loads(BLOCK.format(supports=supports, kind=kind,
                                                      value=value)))


def _gram(points, fixed):
    """Gram matrix of one plane body with components ``fixed`` (0: x, 1: y) at points."""
    points = np.asarray(points, dtype=float)
    modes = rigid_motions(points, np.array([0.5, 0.5]), 1.0)
    rows = np.array([modes[i, :, c] for i, cs in enumerate(fixed) for c in cs])
    return rows.T @ rows


def test_rigid_motions_are_rigid():
    """Every motion has a skew (zero symmetric) gradient: no strain, in 2D and 3D."""
    rng = np.random.default_rng(0)
    for gdim in (2, 3):
        x = rng.random((5, gdim))
        centre = rng.random(gdim)
        modes = rigid_motions(x, centre, 2.0)
        h = 1e-6
        for k in range(modes.shape[1]):
            grad = np.stack([(rigid_motions(x + h * e, centre, 2.0)[:, k]
                              - modes[:, k]) / h for e in np.eye(gdim)], axis=-1)
            np.testing.assert_allclose(grad + grad.transpose(0, 2, 1), 0, atol=1e-8)


@pytest.mark.parametrize("points, fixed, expected", [
    ([[0, 0], [1, 0]], [(0, 1), (1,)], None),  # pin and roller: held
    ([[0, 0], [1, 0]], [(1,), (1,)], "a translation along x"),  # two rollers
    ([[0, 0]], [(0, 1)], "a rotation about (0, 0)"),  # a pin alone
    ([[1, 2], [1, 3]], [(0,), (0,)], "a translation along y"),
    ([[1, 2]], [(0, 1)], "a rotation about (1, 2)"),
])
def test_free_motions_of_point_supports(points, fixed, expected):
    """The motions left free by point supports, and the words for them."""
    free = free_motions(_gram(points, fixed))
    if expected is None:
        assert free.shape[1] == 0
        return
    moved, motion = free_body_motion(free, 1, 2)
    assert list(moved) == [0]
    assert describe(motion, np.array([0.5, 0.5]), 1.0) == expected


def test_free_rotation_in_space():
    """Two pins on the z axis leave the rotation about z free (3D)."""
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    modes = rigid_motions(points, np.zeros(3), 1.0)
    rows = np.vstack([modes[i].T for i in range(2)])
    free = free_motions(rows.T @ rows)
    assert free.shape[1] == 1
    assert describe(free[:, 0], np.zeros(3), 1.0) in ("a rotation about the axis (0, 0, 1)",
                                                       "a rotation about the axis (0, 0, -1)")


@pytest.mark.parametrize("scene, words", [
    (lambda: block(ROLLERS), "body 'block' against a translation along x"),
    (lambda: block(CORNER_XY, "pressure", 1e5), "body 'block' against a rotation about (0, 0)"),
    (lambda: block(CORNER_X, "pressure", 1e5), "body 'block' against a translation along y"),
    (lambda: load_scene("eccentric_blocks", ["contact.1.friction=0"]),  # the interface
     "body 'upper' against a translation along x"),
    (lambda: load_scene("eccentric_blocks", ["contact.0.friction=0", "contact.1.friction=0"]),
     "body 'lower' against a translation along x"),  # either can slide: the first is named
    (lambda: load_scene("eccentric_blocks", ["contact.0.friction=0"]),  # the base alone
     "bodies 'lower', 'upper' together against a translation along x"),
])
def test_a_scene_held_by_nothing_is_refused(scene, words):
    with pytest.raises(SceneError, match="^supports: nothing holds ") as err:
        check_scene(scene(), MPI.COMM_WORLD)
    assert words in str(err.value)


@pytest.mark.parametrize("scene", [
    lambda: block(ROLLERS + CORNER_X),
    lambda: load_scene("punch", ["contact.0.friction=0"]),  # the corner holds x
    lambda: load_scene("eccentric_blocks"),  # friction holds both blocks along x
    lambda: load_scene("brazilian"),  # strips in contact with the cylinder
    lambda: load_scene("two_blocks"),
])
def test_held_scenes_pass(scene):
    check_scene(scene(), MPI.COMM_WORLD)


def test_run_refuses_it_before_writing(tmp_path, capsys):
    """One line, exit 2, and the results folder is not even created."""
    path = tmp_path / f"s{MPI.COMM_WORLD.rank}.toml"
    path.write_text(BLOCK.format(supports=ROLLERS, kind="displacement", value=-1e-4))
    out = tmp_path / f"out{MPI.COMM_WORLD.rank}"
    assert cli.main(["run", str(path), "--out", str(out)]) == cli.EXIT_BAD_INPUT
    assert cli.main(["check", str(path)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert err.count("\n") == 2 and err.startswith("error: supports: nothing holds")
    else:
        assert err == ""
    assert not out.exists()
