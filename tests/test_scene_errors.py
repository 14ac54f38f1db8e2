"""Bad input: one line ``error: <key>: <reason>`` on stderr, exit code 2, no traceback.

These run the command line in-process (``cli.main``) so they are quick; a few go through a
real subprocess to check the exit code and that no traceback is printed.
"""

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import stderr_once

from mpi4py import MPI

from contactdamage import cli
from contactdamage.scene import SceneError, load_scene, resolved_table, scene_from_dict, to_toml

GOOD = """
name = "t"
[geometry]
generator = "block"
mesh_size = 0.5
[materials.block]
preset = "compression"
[[supports]]
group = "bottom"
fix = ["y"]
[[supports]]
point = [0.0, 0.0]
fix = ["x"]
[loading]
kind = "displacement"
value = -1e-4
steps = 2
"""


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return str(path)


BAD = [
    # (scene text or None for the good scene, extra argv, expected key in the message)
    ("", ["/nonexistent/scene.toml"], "scene: no such file"),
    ("name = [", None, "scene: malformed TOML"),
    (GOOD + "\n[bogus]\nx = 1\n", None, "bogus: unknown section"),
    (GOOD.replace("mesh_size = 0.5", "mesh_size = 0.5\nwidht = 2.0"), None,
     "geometry.widht: unknown key"),
    (GOOD.replace("mesh_size = 0.5", 'mesh_size = "fine"'), None,
     "geometry.mesh_size: expected a number"),
    (GOOD.replace('preset = "compression"', 'preset = "compression"\nE = -1.0'), None,
     "materials.block.E: must be > 0"),
    (GOOD.replace('preset = "compression"', 'preset = "compression"\nnu = 0.5'), None,
     "materials.block.nu:"),
    (GOOD.replace('preset = "compression"', 'preset = "granite"'), None,
     "materials.block.preset: must be one of"),
    (GOOD.replace("steps = 2", "steps = 0"), None, "loading.steps: must be >= 1"),
    (GOOD.replace("steps = 2", "steps = 2.5"), None, "loading.steps: expected an integer"),
    (GOOD.replace('fix = ["y"]', 'fix = ["w"]'), None, "supports[0].fix[0]: must be one of"),
    (GOOD.replace('group = "bottom"', 'group = "bottom"\npoint = [0.0, 0.0]'), None,
     "supports[0]: give exactly one of group or point"),
    (GOOD.replace('generator = "block"', 'generator = "sphere"'), None,
     "geometry.generator: must be one of"),
    (GOOD.replace('generator = "block"', 'generator = "file"\npath = "missing.msh"'), None,
     "geometry.path: no such file"),
    (GOOD.replace("[materials.block]\n", "[materials.block]\nkappa0 = 0.0\n"), None,
     "materials.block.kappa0: must be > 0"),
    (GOOD.replace("mesh_size = 0.5", "mesh_size = 0.5\n[model]\ndegree = 3"), None,
     "model.degree: must be 1 or 2"),
    (GOOD, ["--set", "loading.stepz=3"], "loading.stepz: unknown key"),
    (GOOD, ["--set", "nosuch.key=3"], "nosuch.key: unknown key given with --set"),
    (GOOD, ["--set", "novalue"], "--set: expected KEY=VALUE"),
    (GOOD, ["--set", "solver.linear_solver=cholesky"], "solver.linear_solver: must be one of"),
    ("", ["no_such_builtin"], "scene: unknown built-in scene 'no_such_builtin'"),
    (GOOD, ["--set", 'model.regularisation="gradient"', "--set", "model.length=0"],
     "model.length: must be > 0"),
    (GOOD, ["--set", 'model.regularisation="integral"', "--set", "model.length=-0.1"],
     "model.length: must be > 0"),
    (GOOD, ["--set", 'model.regularisation="integral"', "--set", "model.integral_memory=-1"],
     "model.integral_memory: must be >= 0 (GB per rank; 0: never stored), got -1"),
    (GOOD, ["--set", 'model.regularisation="peridynamic"'],
     "model.regularisation: must be one of local, gradient, integral"),
    (GOOD, ["--set", "geometry.notch_depth=2.0", "--set", 'geometry.generator="notched_bar"'],
     "geometry.notch_depth: must be < height"),
    (GOOD, ["--set", "supports.0.ramp=[0.5]"], "supports[0].ramp: expected [start, end]"),
    (GOOD, ["--set", "supports.0.ramp=[0.7, 0.5]"], "supports[0].ramp: expected [start, end]"),
    ("", ["mindlin", "--set", "contact.0.friction=-0.1"], "contact[0].friction: must be >= 0"),
    ("", ["mindlin", "--set", "contact.0.friction_from=1.0"],
     "contact[0].friction_from: must be in [0, 1)"),
    ("", ["mindlin", "--set", "contact.0.gamma=0"], "contact[0].gamma: must be > 0"),
    ("", ["hertz", "--set", "contact.0.gamma=-1"], "contact[0].gamma: must be > 0"),
    ("", ["brazilian", "--set", "geometry.half_disk=true"],
     "geometry.strip_width: a bearing strip goes with the quarter disk"),
    ("", ["brazilian", "--set", "geometry.strip_thickness=-0.004"],
     "geometry.strip_thickness: must be > 0"),
]


HUGE = [
    # Absurd numbers: not finite, or counts past their maxima (integers given as floats are
    # refused like any float), or a mesh that would not fit the machine.
    (GOOD.replace("mesh_size = 0.5", "mesh_size = 1e400"), None,
     "geometry.mesh_size: must be finite, got inf"),
    (GOOD.replace("steps = 2", "steps = 1000000000000000000000000000000"), None,
     "loading.steps: must be <= 100000, got 1000000000000000000000000000000"),
    (GOOD.replace("steps = 2", "steps = 1e30"), None, "loading.steps: expected an integer"),
    (GOOD.replace("steps = 2", "steps = 2.0"), None, "loading.steps: expected an integer"),
    (GOOD, ["--set", "solver.snes_max_it=1e20"], "solver.snes_max_it: expected an integer"),
    (GOOD, ["--set", "solver.snes_max_it=100000000000000000000"],
     "solver.snes_max_it: must be <= 10000"),
    (GOOD, ["--set", "output.profile_points=1e9"], "output.profile_points: expected an integer"),
    (GOOD, ["--set", "output.profile_points=1000000000"],
     "output.profile_points: must be <= 100000"),
    (GOOD, ["--set", "solver.max_step_cuts=1000"], "solver.max_step_cuts: must be <= 50"),
    (GOOD, ["--set", "solver.refactor_iterations=-1"], "solver.refactor_iterations: must be >= 0"),
    (GOOD, ["--set", "solver.refactor_iterations=5000"],
     "solver.refactor_iterations: must be <= 1000"),
    (GOOD, ["--set", "solver.kept_rank=-2"], "solver.kept_rank: must be >= 0 (or -1"),
    (GOOD, ["--set", "solver.energy_tolerance=1.5"], "solver.energy_tolerance: must be in [0, 1)"),
    (GOOD, ["--set", "solver.implex_tolerance=0"], "solver.implex_tolerance: must be > 0"),
    (GOOD, ["--set", "output.every=-99999999999999999999"], "output.every: must be <= "),
    ("", ["two_blocks", "--set", "geometry.lower_divisions=1e12"],
     "geometry.lower_divisions: expected an integer"),
    ("", ["two_blocks", "--set", "geometry.lower_divisions=1000000000000"],
     "geometry.lower_divisions: must be <= 100000"),
    ("", ["two_blocks", "--set", "geometry.diagonal=left", "--set", "geometry.cell=triangle",
          "--set", "geometry.mesh_size=0.01", "--set", "geometry.lower_divisions=100000"],
     "geometry.lower_divisions: the mesh would have about"),
    (GOOD, ["--set", "geometry.mesh_size=1e-4"],
     "geometry.mesh_size: the mesh would have about 2e+08 cells"),
    (GOOD, ["--set", "geometry.mesh_size=5e-324"], "geometry.mesh_size: the mesh would have "
                                                   "about inf cells"),
    (GOOD, ["--set", "geometry.width=1e300"], "geometry.mesh_size: the mesh would have"),
    ("", ["hertz", "--set", "geometry.fine_size=1e-7"],
     "geometry.fine_size: the mesh would have about"),
    ("", ["notched_bar", "--set", "geometry.mesh_size=2e-5"],
     "geometry.mesh_size: the mesh would have about 3e+07 cells"),
    ("", ["hertz_block", "--set", "geometry.width=1e3", "--set", "geometry.height=1e3"],
     "geometry.coarse_size: the mesh would have about"),
    (GOOD, ["--set", "materials.block.E=1e400"], "materials.block.E: must be finite"),
    (GOOD, ["--set", "supports.0.value=-inf"], "supports[0].value: must be finite"),
    ("", ["hertz", "--set", "contact.0.normal=[0.0, nan]"], "contact[0].normal[1]: must be "
                                                            "finite"),
    # Wrong types.
    (GOOD.replace('preset = "compression"', "preset = []"), None,
     "materials.block.preset: expected a string, got []"),
    ("", ["hertz", "--set", "materials.cylinder.preset=1"],
     "materials.cylinder.preset: expected a string, got 1"),
    ("", ["hertz", "--set", "materials.cylinder.preset=granite"],
     "materials.cylinder.preset: must be one of compression, tension, got 'granite'"),
    (GOOD, ["--set", "supports=1"], "supports: expected an array of tables"),
    (GOOD, ["--set", "name=[]"], "name: expected a string"),
    # Names that would not make a results folder; a contact of a boundary with itself.
    (GOOD.replace('name = "t"', 'name = "../../etc"'), None, "name: must not contain '/'"),
    (GOOD.replace('name = "t"', 'name = "a\\\\b"'), None, "name: must not contain '\\\\'"),
    (GOOD.replace('name = "t"', 'name = "a\\tb"'), None, "name: must not contain '\\t'"),
    (GOOD.replace('name = "t"', 'name = ".."'), None, "name: must name a folder, got '..'"),
    (GOOD.replace('name = "t"', 'name = " "'), None, "name: must name a folder"),
    (GOOD.replace('name = "t"', 'name = "' + "n" * 101 + '"'), None,
     "name: must be at most 100 characters (it names the results folder), got 101"),
    ("", ["two_blocks", "--set", "contact.0.master=upper_bottom"],
     "contact[0].master: must differ from slave 'upper_bottom'"),
]


@pytest.mark.parametrize("text, argv, expected", BAD + HUGE)
def test_bad_input_gives_one_line_error(tmp_path, capsys, text, argv, expected):
    args = ["check"]
    if argv and not argv[0].startswith("--"):
        args += argv
    else:
        args += [write(tmp_path, text)] + (argv or [])
    code = cli.main(args)
    err = stderr_once(capsys).strip()
    assert code == cli.EXIT_BAD_INPUT
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {expected}"), err


def test_good_scene_checks(tmp_path, capsys):
    assert cli.main(["check", write(tmp_path, GOOD)]) == 0
    assert capsys.readouterr().out == ("t: ok\n" if MPI.COMM_WORLD.rank == 0 else "")


CONTROL = "\n[control]\nkind = \"opening\"\ncomponent = \"x\"\nvalue = 1e-4\n"
MESH_NAMES = [  # what check finds against the gmsh mesh, as a run would
    (GOOD.replace('group = "bottom"', 'group = "floor"'), None,
     "supports[0].group: no such boundary group 'floor' (groups: bottom, right, top, left)"),
    (GOOD.replace("materials.block", "materials.slab"), None,
     "materials.slab: no such body in the mesh (bodies: block)"),
    (GOOD.replace("[materials.block]", "[materials.slab]\npreset = \"tension\"\n"
                                       "[materials.block]"), None,
     "materials.slab: no such body in the mesh"),
    (GOOD.replace('kind = "displacement"', 'kind = "displacement"\ngroup = "roof"'), None,
     "loading.group: no such boundary group 'roof'"),
    (GOOD.replace('group = "bottom"', "point = [0.3, 0.3]"), None,
     "supports[0].point: no mesh vertex at [0.3, 0.3]"),
    (GOOD + CONTROL + "points = [[0.0, 0.0], [0.3, 1.0]]\n", None,
     "control.points[1]: no mesh vertex at [0.3, 1.0]"),
    ("", ["two_blocks", "--set", "contact.0.slave=upper_top"],
     "contact[0].slave: no such boundary group 'upper_top'"),
    ("", ["two_blocks", "--set", "contact.0.master=lower_free"],
     "contact[0].master: no such boundary group 'lower_free'"),
    ("", ["hertz", "--set", "geometry.fine_size=-1e-3"], "geometry.fine_size: must be > 0"),
]


@pytest.mark.parametrize("text, argv, expected", MESH_NAMES)
def test_check_finds_what_run_would(tmp_path, capsys, text, argv, expected):
    test_bad_input_gives_one_line_error(tmp_path, capsys, text, argv, expected)


def test_check_counts_control_vertices(tmp_path, capsys):
    """A control point where two bodies meet has two vertices: check says so, as run does."""
    text = (Path(__file__).parents[1] / "contactdamage" / "scenes" / "two_blocks.toml").read_text()
    text += CONTROL + "points = [[0.0, 1.0], [1.0, 0.0]]\n"
    assert cli.main(["check", write(tmp_path, text)]) == cli.EXIT_BAD_INPUT
    assert stderr_once(capsys).startswith(
        "error: control.points[0]: 2 mesh vertices at [0.0, 1.0] (bodies meet there)")
    text = text.replace("[[0.0, 1.0], [1.0, 0.0]]", "[[0.0, 0.0], [1.0, 0.0]]")
    assert cli.main(["check", write(tmp_path, text)]) == 0, stderr_once(capsys)


def test_missing_body_and_group_are_caught_when_meshing(shared_tmp, capsys):
    """Names that only the mesh knows: a material for a body the mesh lacks, a missing group."""
    from contactdamage.run import run_scene

    scene = scene_from_dict(__import__("tomllib").loads(
        GOOD.replace('group = "bottom"', 'group = "floor"')))
    with pytest.raises(Exception, match=r"supports\[0\]\.group: no such boundary group 'floor'"):
        run_scene(scene, shared_tmp / "out", quiet=True)
    scene = scene_from_dict(__import__("tomllib").loads(GOOD.replace("materials.block",
                                                                     "materials.slab")))
    with pytest.raises(Exception, match=r"materials\.slab: no such body in the mesh"):
        run_scene(scene, shared_tmp / "out2", quiet=True)


def test_builtin_scenes_validate_and_round_trip():
    """Every built-in scene validates, and its resolved TOML validates to the same scene."""
    import tomllib

    from contactdamage.scene import builtin_scenes

    names = builtin_scenes()
    assert {"block_compression", "block_tension"} <= set(names)
    for name in names:
        scene = load_scene(name)
        again = scene_from_dict(tomllib.loads(to_toml(resolved_table(scene))))
        assert again == scene


def test_overrides_apply():
    scene = load_scene("block_compression", ["loading.steps=7", "materials.block.E=3e10",
                                             'supports.0.fix=["x", "y"]'])
    assert scene.loading.steps == 7
    assert scene.materials["block"].E == 3e10
    assert scene.supports[0].fix == ("x", "y")


def test_auto_scheme_picks_the_scheme_per_model():
    """``solver.scheme = "auto"`` (the punch's) is resolved once the model is known: Newton for
    the gradient model, IMPL-EX for the local one, the staggered loop for the integral one
    and under indirect control."""
    assert load_scene("punch").solver.scheme == "newton"
    assert load_scene("punch", ['model.regularisation="local"']).solver.scheme == "implex"
    auto = ['solver.scheme="auto"']
    assert load_scene("block_compression", auto).solver.scheme == "implex"  # local
    assert load_scene("notched_bar", auto).solver.scheme == "newton"  # gradient
    assert load_scene("notched_bar", [*auto, 'model.regularisation="integral"']
                      ).solver.scheme == "staggered"


def test_overrides_append_array_entries():
    """The index one past the last entry adds a support or a contact; a scene without any
    contact gets its first one; an index beyond that is refused in one line."""
    scene = load_scene("block_compression", ["supports.2.point=[1.0, 0.0]",
                                             'supports.2.fix=["y"]'])
    assert len(scene.supports) == 3 and scene.supports[2].fix == ("y",)
    scene = load_scene("block_compression", ['contact.0.slave="right"',
                                             'contact.0.obstacle="plane"',
                                             "contact.0.point=[1.1, 0.0]",
                                             "contact.0.normal=[-1.0, 0.0]"])
    assert len(scene.contacts) == 1 and scene.contacts[0].slave == "right"
    with pytest.raises(SceneError, match=r"^supports\.5\.fix: no such array entry given with "
                                         r"--set \(there are 2; index 2 adds one\)"):
        load_scene("block_compression", ['supports.5.fix=["y"]'])


@pytest.mark.serial
def test_command_line_exit_codes_without_traceback(tmp_path):
    """The installed command: bad input exits 2 with one line and no traceback."""
    bad = write(tmp_path, GOOD.replace("mesh_size = 0.5", "mesh_size = -0.5"))
    for argv in (["check", bad], ["run", bad, "--out", str(tmp_path / "o")],
                 ["run", "block_compression", "--set", "model.hypothesis=membrane"],
                 ["frobnicate"]):
        proc = subprocess.run([sys.executable, "-m", "contactdamage", *argv],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert proc.stderr.startswith("error: ")
    assert not (tmp_path / "o").exists()  # nothing is written for a rejected scene


@pytest.mark.serial
def test_scenes_lists_builtins():
    proc = subprocess.run([sys.executable, "-m", "contactdamage", "scenes"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "block_compression" in proc.stdout and "block_tension" in proc.stdout


def _entries(node, prefix=()):
    """Every key path of a scene table (into tables and arrays)."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in items:
        yield prefix + (k,)
        if isinstance(v, (dict, list)):
            yield from _entries(v, prefix + (k,))


@pytest.mark.parametrize("name", ["block_compression", "hertz", "mindlin", "eccentric_blocks",
                                  "notched_bar"])
def test_every_entry_of_a_wrong_type_is_a_scene_error(name):
    """A list, a table, a string or a boolean in place of any entry (resolved, so with every
    key), or of any preset (``preset = []`` was a TypeError), is a SceneError or accepted."""
    import copy
    import tomllib

    from contactdamage.scene import SceneError

    data = tomllib.loads(to_toml(resolved_table(load_scene(name))))
    for body in data["materials"].values():
        body["preset"] = "compression"
    for path in list(_entries(data)):
        for bad in ([], {}, "x", True, [{}]):
            changed = copy.deepcopy(data)
            node = changed
            for k in path[:-1]:
                node = node[k]
            node[path[-1]] = bad
            try:
                scene_from_dict(changed)
            except SceneError:
                pass


@pytest.mark.parametrize("replace, expected", [
    (('generator = "block"', 'generator = "' + "x" * 10_000_000 + '"'),
     "geometry.generator: must be one of"),
    (('fix = ["y"]', 'fix = ["y"]\nramp = [' + "0.5, " * 1_000_000 + "]"),
     "supports[0].ramp: expected [start, end]"),
    (("[materials.block]", '[materials."' + "b\\n" * 100_000 + '"]\nE = -1.0'),
     "materials.b b b"),
])
def test_long_values_are_cut(tmp_path, capsys, replace, expected):
    """A 10 MB value (or key) is not echoed whole: the line is cut, with "..."."""
    code = cli.main(["check", write(tmp_path, GOOD.replace(*replace))])
    err = stderr_once(capsys)
    assert code == cli.EXIT_BAD_INPUT
    assert len(err.splitlines()) == 1 and len(err) < 600, err[:1000]
    assert err.startswith(f"error: {expected}") and "..." in err, err


def test_unreadable_scene_files(tmp_path, capsys):
    """Not UTF-8, a folder, a 5000-digit integer: one line each (permissions cannot be tested
    as root; they go the same way, through OSError)."""
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(GOOD.replace('"t"', '"caf\xe9"').encode("latin-1"))
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "folder").mkdir()
    huge = tmp_path / "huge.toml"
    huge.write_text(GOOD.replace("steps = 2", "steps = " + "9" * 5000))
    # rank 0's line, with rank 0's tmp_path: the paths are compared by their names
    for spec, expected in ((bad, "scene: /"),
                           (tmp_path / "folder.toml", "scene: "),
                           (tmp_path / "folder", "scene: "),
                           (huge, "scene: bad value in ")):
        assert cli.main(["check", str(spec)]) == cli.EXIT_BAD_INPUT
        err = stderr_once(capsys)
        assert len(err.splitlines()) == 1 and err.startswith(f"error: {expected}"), err
        if "folder" in str(spec):
            assert "is a folder, not a scene file" in err
        if spec == bad:
            assert "/latin1.toml is not UTF-8 text (byte " in err, err
    assert cli.main(["check", write(tmp_path, GOOD), "--set", "loading.steps=" + "9" * 5000]) \
        == cli.EXIT_BAD_INPUT
    assert stderr_once(capsys).startswith("error: loading.steps: bad value given with --set")


def test_a_folder_does_not_shadow_a_builtin_scene(tmp_path, monkeypatch, capsys):
    """``check hertz`` where a folder ``hertz`` exists reads the built-in; a file ``hertz``
    is read, with a warning that names both."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "hertz").mkdir()
    assert cli.main(["check", "hertz"]) == 0
    assert capsys.readouterr().out.strip() == (f"{load_scene('hertz').name}: ok"
                                               if MPI.COMM_WORLD.rank == 0 else "")
    (tmp_path / "hertz").rmdir()
    (tmp_path / "hertz").write_text(GOOD)
    with pytest.warns(UserWarning, match="'hertz' is both a file here and a built-in scene; "
                                         "reading the file"):
        assert load_scene("hertz").name == "t"
    assert cli.main(["check", "./hertz"]) == 0  # a path is a path: no warning
    assert stderr_once(capsys) == ""


def test_version_and_help_on_every_subcommand(capsys):
    """--version names this package and its DOLFINx; every subcommand's help says what its
    arguments are."""
    import dolfinx

    from contactdamage import __version__, cli

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == \
        f"contactdamage {__version__} (DOLFINx {dolfinx.__version__})"
    for command in ("run", "check", "mesh"):
        with pytest.raises(SystemExit):
            cli.main([command, "--help"])
        text = capsys.readouterr().out
        assert "a .toml scene file or a built-in scene name" in text
        assert "override a scene entry" in text


def test_petsc_options_on_the_command_line_reach_the_solver_for_that_run(tmp_path, capfd):
    """``contactdamage run ... -cd_ksp_converged_reason``: PETSc prints the reason of every
    displacement solve (its own stdout, rank 0's under MPI), and the option is gone once the
    run is over."""
    from mpi4py import MPI

    from petsc4py import PETSc

    code = cli.main(["run", "hertz", "--out", str(tmp_path / "h"), "--quiet",
                     "--set", "geometry.mesh_size=0.02", "--set", "geometry.fine_size=1e-3",
                     "--set", "output.fields=false", "--set", "output.plots=false",
                     "-cd_ksp_converged_reason", "--set", "loading.steps=2"])
    assert code == 0
    printed = capfd.readouterr().out
    assert MPI.COMM_WORLD.rank > 0 or "Linear cd_ solve converged due to" in printed
    assert not PETSc.Options().hasName("cd_ksp_converged_reason")


@pytest.mark.parametrize("extra, stray", [(["--bogus", "3"], "--bogus 3"), (["stray"], "stray"),
                                          (["-cd_pc_type", "lu", "stray"], "stray")])
def test_an_argument_that_is_no_petsc_option_is_refused(capsys, extra, stray):
    with pytest.raises(SystemExit) as stopped:
        cli.main(["run", "hertz", *extra])
    assert stopped.value.code == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"unrecognized arguments: {stray} (" in err
