"""A study's options and ``--quick``: one rule, for every demo.

Each study module holds its options as data: ``DEFAULT`` (option name -> value; None leaves
the scene file's own value) and ``QUICK`` (the values of its quick mode, a coarser and
shorter run of seconds). A demo declares each option with ``default=None`` and calls
:func:`settle`: an option given on the command line wins; an option left out takes the quick
value under ``--quick`` and the default otherwise. ``--quick --mesh-size 0.03`` is therefore
a quick run on a 0.03 m mesh, in every demo.
"""

from __future__ import annotations

import argparse
from pathlib import Path

# The options that are scene keys, by name.
SCENE_KEYS = {"mesh_size": "geometry.mesh_size", "fine_size": "geometry.fine_size",
              "steps": "loading.steps", "value": "loading.value"}


def add_quick(parser: argparse.ArgumentParser, quick: dict) -> None:
    """``--quick``, its help naming the study's quick values."""
    values = ", ".join(f"{name.replace('_', '-')} {_shown(v)}" for name, v in quick.items())
    parser.add_argument("--quick", action="store_true",
                        help=f"a quick run: {values} (an option given explicitly wins)")


def add_folders(parser: argparse.ArgumentParser, out: str | None, tables: str) -> None:
    """``--out``, the parent folder of the study's runs (default ``out``; no option when
    None), and ``--table``, the folder of its tables (default ``results``: neither a demo nor
    a test changes a tracked file; ``make demos`` and ``make studies`` give the committed
    ``docs/results``)."""
    if out is not None:
        parser.add_argument("--out", type=Path, default=Path(out),
                            help=f"parent folder of the runs' results ({out})")
    parser.add_argument("--table", type=Path, default=Path("results"),
                        help=f"folder of {tables} (results; make demos, make studies: "
                             "docs/results)")


def settle(args: argparse.Namespace, default: dict, quick: dict) -> argparse.Namespace:
    """Give every option of the study that the command line left out (None) its value.

    Args:
        args: The parsed command line, with ``quick``.
        default: The study's options (name -> value).
        quick: The values of its quick mode (a subset of the names).

    Returns:
        ``args``, completed.
    """
    for name in default.keys() | quick.keys():
        if getattr(args, name, None) is None:
            setattr(args, name, quick[name] if args.quick and name in quick
                    else default.get(name))
    return args


def scene_overrides(settings: dict) -> list[str]:
    """``KEY=VALUE`` overrides of the settings that are scene keys (``SCENE_KEYS``) and set.

    In the order of ``SCENE_KEYS``; a None value leaves the scene's own.
    """
    return [f"{key}={settings[name]!r}" for name, key in SCENE_KEYS.items()
            if settings.get(name) is not None]


def _shown(value) -> str:
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    return str(value)
