"""Command line: ``contactdamage run | check | mesh | scenes``.

``run`` passes PETSc options given after its own (``-cd_snes_monitor``,
``-cd_pc_type hypre``: a name with one dash, then its value if it has one) to PETSc's
options database, as ``PETSC_OPTIONS`` would.

Exit codes: 0 success, 2 bad input (one line ``error: <key>: <reason>`` on stderr; an
unusable or busy ``--out`` folder is ``error: --out: <reason>``), 3 a run that did not
converge (its results up to the last converged step are on disk), 4 an unexpected error on
some rank under MPI (one line from that rank; every rank is ended), 5 results that could not
be written (a full disk: one line; the steps written before stay readable), 130 / 143 a run
ended by SIGINT / SIGTERM after its last completed step (the summary says so).
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
import warnings
from pathlib import Path

from contactdamage.scene import SceneError, builtin_scenes, load_scene, one_line

EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3
EXIT_INTERNAL = 4  # an unexpected error under MPI: every rank is ended
EXIT_WRITE = 5  # the results could not be written (a full disk): the steps before are intact


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, like every other bad input
        sys.stderr.write(f"error: arguments: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


# A PETSc option's name: one dash, a letter, then letters, digits and underscores.
_PETSC_NAME = re.compile(r"-[A-Za-z][A-Za-z0-9_]*")


def _petsc_options(tokens: list[str]) -> str:
    """The PETSc options among the arguments argparse did not know, as one string for
    ``PETSc.Options().insertString``; anything else is a bad argument (exit 2)."""
    # each token is an option's name or the one value after a name: "-a 1 stray" is refused
    stray = [token for i, token in enumerate(tokens) if not _PETSC_NAME.fullmatch(token)
             and (i == 0 or not _PETSC_NAME.fullmatch(tokens[i - 1]))]
    if stray:
        _parser().error(f"unrecognized arguments: {' '.join(stray)} (PETSc options are "
                        "-name [value], after the scene and the options of run)")
    return " ".join(tokens)


@contextlib.contextmanager
def _petsc_database(options: str):
    """PETSc's options database with ``options`` in it for the run, and without the ones
    they added after it (``main`` may be called again in the same process: the tests)."""
    if not options:
        yield
        return
    from petsc4py import PETSc

    database = PETSc.Options()
    before = set(database.getAll())
    database.insertString(options)
    try:
        yield
    finally:
        for key in set(database.getAll()) - before:
            database.delValue(key)


def _version() -> str:
    """This package's version and the DOLFINx it runs on (without importing DOLFINx)."""
    from importlib import metadata

    from contactdamage import __version__

    try:
        dolfinx = metadata.version("fenics-dolfinx")
    except metadata.PackageNotFoundError:
        dolfinx = "not found"
    return f"contactdamage {__version__} (DOLFINx {dolfinx})"


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="contactdamage", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a scene and write its results")
    run.add_argument("scene", nargs="?", help="a .toml scene file or a built-in scene name")
    run.add_argument("--out", type=Path, help="results folder (default results/<name>)")
    run.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="override a scene entry, e.g. loading.steps=10")
    run.add_argument("--restart", type=Path, metavar="DIR",
                     help="continue the run whose results are in DIR from its last checkpoint "
                          "(no scene, no --out; --set only solver.max_steps and "
                          "solver.max_wall_time)")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    check = sub.add_parser("check", help="validate a scene (and its names against its mesh) "
                                         "without running it")
    check.add_argument("scene", help="a .toml scene file or a built-in scene name")
    check.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE", help="override a scene entry, as for run")
    mesh = sub.add_parser("mesh", help="write a scene's mesh as a .msh file (gmsh)")
    mesh.add_argument("scene", help="a .toml scene file or a built-in scene name")
    mesh.add_argument("--out", type=Path, help="the .msh file (default meshes/<name>.msh)")
    mesh.add_argument("--set", dest="overrides", action="append", default=[],
                      metavar="KEY=VALUE", help="override a scene entry, as for run")
    sub.add_parser("scenes", help="list the built-in scenes")
    return parser


def _warn_line(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(f"warning: {message}\n")


def _rank() -> int:
    from mpi4py import MPI

    return MPI.COMM_WORLD.rank


def _abort_other_ranks(err: Exception) -> None:
    """Under MPI, an error that only some ranks meet would leave the others waiting in a
    collective forever: say it in one line and end every rank (exit 4). Serially the
    error goes on up, traceback and all (it is a bug)."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    if comm.size == 1:
        return
    sys.stderr.write(f"error: rank {comm.rank}: {type(err).__name__}: {one_line(err, 300)}\n")
    sys.stderr.flush()
    comm.Abort(EXIT_INTERNAL)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    args, unknown = _parser().parse_known_args(argv)
    if unknown and args.command != "run":
        _parser().error(f"unrecognized arguments: {' '.join(unknown)}")
    petsc_options = _petsc_options(unknown)
    warnings.showwarning = _warn_line
    if args.command == "scenes":
        for name, description in builtin_scenes().items():
            print(f"{name:24s} {description}")
        return 0
    restart = args.command == "run" and args.restart is not None
    if args.command == "run" and not restart and args.scene is None:
        _parser().error("the following arguments are required: scene (or --restart DIR)")
    try:
        if restart:
            from contactdamage.run import restart_scene

            if args.scene is not None or args.out is not None:
                raise SceneError("--restart", "continues the run in its own folder: give no "
                                              "scene and no --out with it")
            scene = restart_scene(args.restart, args.overrides)
        else:
            scene = load_scene(args.scene, args.overrides)
        if args.command == "check":  # the names against the gmsh mesh, then as a run would
            from mpi4py import MPI

            from contactdamage.geometry import check_names
            from contactdamage.run import check_scene

            check_names(scene)
            check_scene(scene, MPI.COMM_WORLD)
            if _rank() == 0:
                print(f"{scene.name}: ok")
            return 0
        if args.command == "mesh":
            from contactdamage.geometry import write_msh

            out = args.out or Path("meshes") / f"{scene.name}.msh"
            write_msh(scene.geometry, out)
            print(f"{scene.name}: mesh written to {out}")
            return 0
        from mpi4py import MPI

        from contactdamage.output import ResultsWriteError
        from contactdamage.run import Interrupted, StopSignals, run_scene

        out = args.restart or args.out or Path("results") / scene.name
        try:
            with StopSignals() as stop, _petsc_database(petsc_options):
                summary = run_scene(scene, out, MPI.COMM_WORLD, quiet=args.quiet, stop=stop,
                                    restart=restart)
        except Interrupted as err:
            if MPI.COMM_WORLD.rank == 0:
                sys.stderr.write(f"{err}: the completed steps and summary.json are in {out}\n")
            return err.exit_code
        except ResultsWriteError as err:  # raised on every rank
            if MPI.COMM_WORLD.rank == 0:
                sys.stderr.write(f"error: --out: cannot write the results: {err.strerror}; "
                                 f"the steps written before are readable in {out}\n")
            return EXIT_WRITE
    except SceneError as err:
        if _rank() == 0:  # every rank has it (collective checks): printed once
            sys.stderr.write(f"error: {err}\n")
        return EXIT_BAD_INPUT
    except Exception as err:
        _abort_other_ranks(err)
        raise
    return 0 if summary["converged"] else EXIT_NOT_CONVERGED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
