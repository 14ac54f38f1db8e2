"""Scene files: the TOML schema, its defaults and its validation.

A scene is everything one run needs: geometry, model, materials, supports, loading,
solver and output options. ``load_scene`` turns a TOML file (or a built-in name) into a
frozen :class:`Scene`; every problem is reported as a :class:`SceneError` whose message is
``<key>: <reason>`` with the dotted key of the offending entry. This module imports no
dolfinx, so scene files can be checked anywhere.

The keys are documented in ``docs/scenes.md``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import typing
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

from contactdamage import gaussian_weights, mazars

COMPONENTS = ("x", "y", "z")


class SceneError(ValueError):
    """A scene entry is missing, unknown or has a bad value.

    Args:
        key: Dotted path of the entry, e.g. ``materials.block.E``.
        reason: Why it was rejected.
    """

    def __init__(self, key: str, reason: str):
        key, reason = one_line(key, MAX_KEY_CHARS), one_line(reason, MAX_REASON_CHARS)
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


MAX_KEY_CHARS = 100  # a key or an echoed value is cut to this many characters, with "..."
MAX_REASON_CHARS = 400
MAX_VALUE_CHARS = 80


def one_line(text: str, limit: int) -> str:
    """``text`` on one line (runs of whitespace made one space), cut to ``limit``."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _show(value: Any) -> str:
    """``repr(value)`` cut to a readable length for an error message."""
    try:
        text = repr(value)
    except ValueError:  # an integer of more than 4300 digits
        text = f"an integer of {value.bit_length()} bits"
    if len(text) > MAX_VALUE_CHARS:
        text = text[: MAX_VALUE_CHARS - 3] + "..."
    return text


# --- sections ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    """Where the mesh comes from.

    ``generator`` is a built-in gmsh builder (``block``) or ``file`` (a ``.msh`` with
    physical groups named after bodies and boundaries). ``diagonal`` (``"left"``,
    ``"right"``, ``"alternate"``; empty: unstructured) makes ``block`` and ``two_blocks``
    structured triangle meshes whose diagonals all lean that way (the mesh-alignment study).
    """

    generator: str = "block"
    path: str = ""
    width: float = 1.0
    height: float = 1.0
    mesh_size: float = 0.05
    cell: str = "triangle"
    notch_width: float = 0.01
    notch_depth: float = 0.02
    band_width: float = 0.0
    coarse_size: float = 0.01
    radius: float = 0.1
    fine_size: float = 1e-3
    fine_radius: float = 0.01
    half_disk: bool = False
    strip_width: float = 0.0
    strip_thickness: float = 0.0
    upper_width: float = 0.0
    upper_height: float = 0.0
    upper_offset: float = 0.0
    interface: str = "matched"
    lower_divisions: int = 0
    upper_divisions: int = 0
    diagonal: str = ""


@dataclass(frozen=True)
class Model:
    """Kinematics and discretisation."""

    hypothesis: str = "plane_stress"
    thickness: float = 1.0
    degree: int = 1
    regularisation: str = "local"
    length: float = 0.075
    integral_memory: float = gaussian_weights.DEFAULT_MEMORY_LIMIT


@dataclass(frozen=True)
class Support:
    """Dirichlet support: fixed components on a facet group, or at one point.

    The components are held at ``value`` (m); with ``ramp = [a, b]`` they move from 0 to
    ``value`` as the load factor goes from ``a`` to ``b`` (held at 0 before, at ``value``
    after): a second load stage, such as the tangential shift of Cattaneo-Mindlin.
    """

    group: str = ""
    point: tuple[float, ...] = ()
    fix: tuple[str, ...] = ()
    value: float = 0.0
    ramp: tuple[float, ...] = ()


@dataclass(frozen=True)
class Loading:
    """Monotonic loading applied in ``steps`` equal increments of the load factor.

    ``kind = "displacement"``: component ``component`` of the facets of ``group`` moves by
    ``value`` (m) at load factor 1. ``kind = "pressure"``: a pressure ``value`` (Pa,
    positive pushes into the body) acts on ``group``. ``ramp_to`` (0 < ramp_to <= 1): the
    load reaches ``value`` at that load factor and is held after (a two-stage load with an
    obstacle ``motion_from``).
    """

    kind: str = "displacement"
    group: str = "top"
    component: str = "y"
    value: float = -1e-3
    steps: int = 20
    ramp_to: float = 1.0


@dataclass(frozen=True)
class Solver:
    """Staggered loop, SNES and step control."""

    max_staggered_iterations: int = 200
    damage_tolerance: float = 1e-6
    residual_tolerance: float = 1e-6
    snes_rtol: float = 1e-10
    snes_atol: float = 1e-12
    snes_max_it: int = 25
    linear_solver: str = "auto"
    refactor_iterations: int = 0
    kept_rank: int = -1  # -1: linear.AUTO_RANK where every body is elastic, else 0
    scheme: str = "staggered"
    damage_acceleration: str = "anderson"
    max_step_cuts: int = 6
    growth_iterations: int = 5
    path: str = "auto"
    max_steps: int = 2000
    max_wall_time: float = 0.0
    kink_tolerance: float = 5e-2
    energy_tolerance: float = 0.0
    implex_tolerance: float = 1e-2


@dataclass(frozen=True)
class Control:
    """Indirect displacement control (path following) instead of driving the load factor.

    ``kind = "opening"``: the control quantity is the relative displacement
    ``u_c(p2) - u_c(p1)`` in component ``component`` of the two mesh vertices ``points``
    (e.g. across a notch mouth). ``kind = "strain"``: it is the largest driving strain
    (equivalent strain, or its nonlocal average) of the damageable bodies.
    ``kind = "strain_increment"``: each step raises the driving strain by the same amount
    at the point where it grows most (the control is the sum of these increments), so a
    new damage zone cannot open faster than the step allows. It is raised in ``steps``
    equal increments to ``value``;
    the load factor becomes an unknown of each step and may decrease (snap-back). The run
    also ends when the load factor falls below ``min_load_fraction`` of its peak.
    """

    kind: str = "opening"
    points: tuple[tuple[float, ...], ...] = ()
    component: str = "x"
    value: float = 0.0
    steps: int = 50
    min_load_fraction: float = 0.01
    tolerance: float = 1e-9


@dataclass(frozen=True)
class Contact:
    """Contact of a facet group against a rigid obstacle.

    The obstacle is a plane (``point``, outward ``normal`` pointing to the side the body is
    on) or a circle (``centre``, ``radius``; the body is ``side = "outside"`` or
    ``"inside"`` of it). It translates by ``load factor * motion``, or from ``motion_from``
    on by ``(load factor - motion_from) / (1 - motion_from) * motion``. ``method`` is
    ``"penalty"`` (stiffness ``gamma E / h``) or ``"nitsche"`` (Chouly-Hild-Renard, with
    ``theta`` = 1, 0 or -1). ``friction`` is Coulomb's coefficient (0: frictionless, and
    no friction term at all), on the slip increment of each load step; with
    ``friction_from = a`` the contact is frictionless up to load factor ``a`` (a
    frictionless normal stage before a tangential one). ``master`` (instead of an obstacle)
    names the facet group of another body, paired through ``projection``.
    """

    slave: str = ""
    master: str = ""
    projection: str = "mortar"
    obstacle: str = "plane"
    point: tuple[float, ...] = ()
    normal: tuple[float, ...] = ()
    centre: tuple[float, ...] = ()
    radius: float = 0.0
    side: str = "outside"
    motion: tuple[float, ...] = ()
    motion_from: float = 0.0
    method: str = "penalty"
    gamma: float = 100.0
    theta: int = 1
    friction: float = 0.0
    friction_from: float = 0.0


@dataclass(frozen=True)
class Output:
    """What a run writes."""

    fields: bool = True
    every: int = 1
    plots: bool = True
    profile: tuple[float, ...] = ()
    profile_points: int = 201
    force: str = "load"
    checkpoint: bool = True


@dataclass(frozen=True)
class Scene:
    """A validated scene."""

    name: str
    description: str
    geometry: Geometry
    model: Model
    materials: dict[str, mazars.MazarsParameters]
    supports: tuple[Support, ...]
    loading: Loading
    solver: Solver
    output: Output
    contacts: tuple[Contact, ...] = ()
    control: Control | None = None
    source: dict = field(repr=False, compare=False, default_factory=dict)

    @property
    def dim(self) -> int:
        """Geometric dimension of the model."""
        return 3 if self.model.hypothesis == "3d" else 2


# --- generic checks -----------------------------------------------------------------------


MAX_INT = 10**9  # any integer entry; the counts below have their own, lower, maxima
INT_LIMITS = {
    "loading.steps": 100_000,
    "control.steps": 100_000,
    "solver.max_staggered_iterations": 100_000,
    "solver.snes_max_it": 10_000,
    "solver.growth_iterations": 10_000,
    "solver.max_step_cuts": 50,
    "solver.refactor_iterations": 1000,  # GMRES on a kept factorisation goes to twice this
    "solver.kept_rank": 100_000,
    "solver.max_steps": 1_000_000,
    "output.every": 1_000_000,
    "output.profile_points": 100_000,
    "geometry.lower_divisions": 100_000,
    "geometry.upper_divisions": 100_000,
}


def _check_type(key: str, value: Any, expected: Any) -> Any:
    """Coerce ``value`` to the annotated type ``expected`` or raise SceneError."""
    if expected is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(key, f"expected a number, got {_show(value)}")
        if not math.isfinite(value):
            raise SceneError(key, f"must be finite, got {_show(value)}")
        return float(value)
    if expected is int:  # a TOML integer: 2.0 and 1e30 are floats, and refused
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(key, f"expected an integer, got {_show(value)}")
        limit = INT_LIMITS.get(re.sub(r"\[\d+\]", "", key), MAX_INT)
        if abs(value) > limit:
            raise SceneError(key, f"must be <= {limit}, got {_show(value)}")
        return value
    if expected is bool:
        if not isinstance(value, bool):
            raise SceneError(key, f"expected true or false, got {_show(value)}")
        return value
    if expected is str:
        if not isinstance(value, str):
            raise SceneError(key, f"expected a string, got {_show(value)}")
        return value
    if expected == tuple[tuple[float, ...], ...]:
        if not isinstance(value, list) or not all(isinstance(v, list) for v in value):
            raise SceneError(key, f"expected a list of points [[x, y], ...], got {_show(value)}")
        return tuple(_check_type(f"{key}[{i}]", v, tuple[float, ...]) for i, v in enumerate(value))
    if expected in (tuple[float, ...], tuple[str, ...]):
        if not isinstance(value, list):
            raise SceneError(key, f"expected a list, got {_show(value)}")
        item = float if expected == tuple[float, ...] else str
        return tuple(_check_type(f"{key}[{i}]", v, item) for i, v in enumerate(value))
    raise TypeError(f"no check for {expected}")  # pragma: no cover - schema error


def _build(cls, table: Any, key: str):
    """Build dataclass ``cls`` from a TOML table, rejecting unknown keys and bad types."""
    if not isinstance(table, dict):
        raise SceneError(key, f"expected a table, got {_show(table)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in table.items():
        if name not in hints:
            raise SceneError(f"{key}.{name}", f"unknown key (expected one of {', '.join(hints)})")
        kwargs[name] = _check_type(f"{key}.{name}", value, hints[name])
    return cls(**kwargs)


def _positive(key: str, value: float) -> None:
    if value <= 0:
        raise SceneError(key, f"must be > 0, got {_show(value)}")


def _one_of(key: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise SceneError(key, f"must be one of {', '.join(choices)}, got {_show(value)}")


# --- sections' own checks -----------------------------------------------------------------

GENERATORS = ("block", "notched_bar", "hertz", "cylinder_on_block", "two_blocks", "file")
CELLS = ("triangle", "quadrilateral")
DIAGONALS = ("left", "right", "alternate")
HYPOTHESES = ("plane_stress", "plane_strain", "3d")
REGULARISATIONS = ("local", "gradient", "integral")
LOAD_KINDS = ("displacement", "pressure", "none")
LINEAR_SOLVERS = ("auto", "mumps", "lu", "gamg", "amg")
PRESETS = {"compression": mazars.COMPRESSION, "tension": mazars.TENSION}


def _check_geometry(g: Geometry, base: Path | None) -> Geometry:
    _one_of("geometry.generator", g.generator, GENERATORS)
    _one_of("geometry.cell", g.cell, CELLS)
    for name in ("width", "height", "mesh_size", "notch_width", "notch_depth", "coarse_size"):
        _positive(f"geometry.{name}", getattr(g, name))
    if g.band_width < 0:
        raise SceneError("geometry.band_width", f"must be >= 0, got {g.band_width}")
    if g.diagonal:
        _one_of("geometry.diagonal", g.diagonal, DIAGONALS)
        if g.cell != "triangle":  # a diagonal splits a quadrilateral into two triangles
            raise SceneError("geometry.diagonal", f"needs cell = 'triangle', got {_show(g.cell)}")
        if g.generator not in ("block", "two_blocks"):
            raise SceneError("geometry.diagonal", "only the block and two_blocks generators make "
                                                  f"structured triangles, not {_show(g.generator)}")
    if g.generator == "notched_bar":
        if g.notch_depth >= g.height:
            raise SceneError("geometry.notch_depth", f"must be < height {g.height}")
        if g.notch_width >= g.width:
            raise SceneError("geometry.notch_width", f"must be < width {g.width}")
    if g.generator in ("hertz", "cylinder_on_block"):
        for name in ("radius", "fine_size", "fine_radius"):
            _positive(f"geometry.{name}", getattr(g, name))
        if g.fine_radius >= g.radius:
            raise SceneError("geometry.fine_radius", f"must be < radius {g.radius}")
    if (g.strip_width or g.strip_thickness) and g.generator != "file":  # a file has its own
        if g.generator != "hertz" or g.half_disk:
            raise SceneError("geometry.strip_width", "a bearing strip goes with the quarter "
                                                     "disk of the hertz generator only")
        for name in ("strip_width", "strip_thickness"):
            _positive(f"geometry.{name}", getattr(g, name))
        if g.strip_width >= g.radius:
            raise SceneError("geometry.strip_width", f"must be < radius {g.radius}")
    if g.generator == "cylinder_on_block" and g.width < g.radius:
        raise SceneError("geometry.width", f"must be >= radius {g.radius} (the block's top "
                                           "must cover the arc)")
    if g.generator == "two_blocks":
        _one_of("geometry.interface", g.interface, ("matched", "nonmatching"))
        for name in ("upper_width", "upper_height", "upper_offset", "lower_divisions",
                     "upper_divisions"):
            if getattr(g, name) < 0:
                raise SceneError(f"geometry.{name}", f"must be >= 0, got {getattr(g, name)}")
        width = g.upper_width or g.width
        if g.upper_offset + width > g.width * (1 + 1e-12):
            raise SceneError("geometry.upper_width",
                             "the upper block must rest within the lower block's top")
        if g.cell == "quadrilateral" and (g.upper_offset > 0 or width < g.width):
            raise SceneError("geometry.cell", "two_blocks makes quadrilaterals only for blocks "
                                              "of equal width; use triangle")
    _check_cell_count(g)
    if g.generator == "file":
        if not g.path:
            raise SceneError("geometry.path", "required when geometry.generator = 'file'")
        path = Path(g.path)
        if not path.is_absolute() and base is not None:
            path = base / path
        if not path.is_file():
            raise SceneError("geometry.path", f"no such file: {path}")
        g = dataclasses.replace(g, path=str(path.resolve()))
    return g


MAX_CELLS_2D = 5e6  # about what a 2D run fits in a few GiB (24 GiB, 2 cores here)


def estimate_cells(g: Geometry) -> dict[str, float]:
    """A rough count of the cells the mesh generator would make, before meshing.

    Returns:
        The count split by the entry that sets the element size of each part (e.g.
        ``{"geometry.mesh_size": ..., "geometry.fine_size": ...}``); empty for a mesh file.
        Ratios are taken one length at a time, so tiny sizes give ``inf``, not an error.
    """
    per = 1.0 if g.cell == "quadrilateral" else 2.0  # cells per size-by-size square

    def cells(a: float, b: float, size: float) -> float:  # an a-by-b region at size
        return per * max(1.0, a / size) * max(1.0, b / size)

    out: dict[str, float] = {}

    def add(key: str, count: float) -> None:
        out[f"geometry.{key}"] = out.get(f"geometry.{key}", 0.0) + count

    ms, w, h = g.mesh_size, g.width, g.height
    if g.generator == "block":
        add("mesh_size", cells(w, h, ms))
    elif g.generator == "notched_bar":
        if g.band_width > 0:
            band = min(2.0 * g.band_width, w)
            add("mesh_size", cells(band, h, ms))
            if band < w:
                add("coarse_size" if g.coarse_size > ms else "mesh_size",
                    cells(w - band, h, max(g.coarse_size, ms)))
        else:
            add("mesh_size", cells(w, h, ms))
    elif g.generator in ("hertz", "cylinder_on_block"):
        r, fine = g.radius, min(g.fine_size, ms)
        disk = (0.5 if g.half_disk else 0.25) * math.pi  # the disk's area over r**2
        add("mesh_size", disk * cells(r, r, ms))
        zone = 0.5 * math.pi if g.generator == "hertz" else math.pi  # fine zone / fr**2
        add("fine_size", zone * cells(g.fine_radius, g.fine_radius, fine))
        if g.generator == "cylinder_on_block":
            add("coarse_size" if g.coarse_size > ms else "mesh_size",
                cells((2 if g.half_disk else 1) * w, h, max(g.coarse_size, ms)))
    elif g.generator == "two_blocks":
        w2, h2 = g.upper_width or w, g.upper_height or h
        n1 = g.lower_divisions or max(1.0, w2 / ms)
        n2 = n1 if g.interface == "matched" else (g.upper_divisions or 1.3 * n1)
        if g.diagonal or g.cell == "quadrilateral":  # structured grids
            rows1, rows2 = max(1.0, h / ms), max(1.0, h2 / ms)
            key = "lower_divisions" if g.lower_divisions else "mesh_size"
            add(key, per * n1 * max(1.0, w / w2) * rows1)
            add("upper_divisions" if g.upper_divisions else key, per * n2 * rows2)
        else:
            add("mesh_size", cells(w, h, ms) + cells(w2, h2, ms))
            add("lower_divisions" if g.lower_divisions else "mesh_size", 2 * per * n1)
            add("upper_divisions" if g.upper_divisions else "mesh_size", 2 * per * n2)
    return out


def _check_cell_count(g: Geometry) -> None:
    counts = estimate_cells(g)
    total = sum(counts.values())
    if total > MAX_CELLS_2D:
        key = max(counts, key=counts.get)
        raise SceneError(key, f"the mesh would have about {total:.2g} cells (at most "
                              f"{MAX_CELLS_2D:.0e} fit in memory): make the mesh coarser "
                              "or the geometry smaller")


def _check_model(m: Model) -> None:
    _one_of("model.hypothesis", m.hypothesis, HYPOTHESES)
    _one_of("model.regularisation", m.regularisation, REGULARISATIONS)
    _positive("model.thickness", m.thickness)
    if m.degree not in (1, 2):
        raise SceneError("model.degree", f"must be 1 or 2, got {_show(m.degree)}")
    if m.regularisation != "local":
        _positive("model.length", m.length)
    if not m.integral_memory >= 0:
        raise SceneError("model.integral_memory", "must be >= 0 (GB per rank; 0: never stored)"
                         f", got {_show(m.integral_memory)}")


@dataclass(frozen=True)
class ElasticParameters(mazars.MazarsParameters):
    """A body that never damages (``elastic = true``): only ``E`` and ``nu`` matter.

    It is a Mazars material whose threshold ``kappa0`` is out of reach of any small strain,
    so the damage code returns ``D = 0`` everywhere (and skips its points:
    ``never_damages``); verification scenes (Hertz contact) use it.
    """

    never_damages: ClassVar[bool] = True

    @classmethod
    def of(cls, E: float, nu: float) -> ElasticParameters:
        with warnings.catch_warnings():  # kappa0 is outside the concrete range on purpose
            warnings.simplefilter("ignore", mazars.MazarsRangeWarning)
            return cls(E=E, nu=nu, kappa0=ELASTIC_KAPPA0, A_t=1.0, B_t=1e4, A_c=1.0, B_c=1e3)


ELASTIC_KAPPA0 = 1e10  # an equivalent strain no small-strain computation reaches


def _pop_preset(table: dict, key: str) -> str | None:
    """Take ``preset`` out of a material table: None, or the name of a preset."""
    preset = table.pop("preset", None)
    if preset is not None:
        _one_of(f"{key}.preset", _check_type(f"{key}.preset", preset, str), tuple(PRESETS))
    return preset


def _build_elastic(table: dict, key: str) -> ElasticParameters:
    values: dict[str, Any] = {}
    preset = _pop_preset(table, key)
    if preset is not None:
        values = {"E": PRESETS[preset].E, "nu": PRESETS[preset].nu}
    for name, value in table.items():
        if name not in ("E", "nu"):
            raise SceneError(f"{key}.{name}", "not used by an elastic material "
                                              "(elastic = true takes E and nu)")
        values[name] = _check_type(f"{key}.{name}", value, float)
    for name in ("E", "nu"):
        if name not in values:
            raise SceneError(f"{key}.{name}", "missing (give it or a preset)")
    try:
        return ElasticParameters.of(values["E"], values["nu"])
    except ValueError as err:
        field_name, reason = str(err).split(":", 1)
        raise SceneError(f"{key}.{field_name}", reason.strip()) from None


def _build_material(table: Any, key: str) -> mazars.MazarsParameters:
    if not isinstance(table, dict):
        raise SceneError(key, f"expected a table, got {_show(table)}")
    table = dict(table)
    if _check_type(f"{key}.elastic", table.pop("elastic", False), bool):
        return _build_elastic(table, key)
    preset = _pop_preset(table, key)
    values: dict[str, Any] = {}
    if preset is not None:
        values = dataclasses.asdict(PRESETS[preset])
    names = [f.name for f in dataclasses.fields(mazars.MazarsParameters)]
    for name, value in table.items():
        if name not in names:
            raise SceneError(f"{key}.{name}",
                             f"unknown key (expected preset or {', '.join(names)})")
        values[name] = _check_type(f"{key}.{name}", value, float)
    missing = [n for n in names if n not in values and n not in ("beta", "D_max")]
    if missing:
        raise SceneError(f"{key}.{missing[0]}", "missing (give it or a preset)")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", mazars.MazarsRangeWarning)
            params = mazars.MazarsParameters(**values)
    except ValueError as err:  # the message is "<field>: <reason>"
        field_name, reason = str(err).split(":", 1)
        raise SceneError(f"{key}.{field_name}", reason.strip()) from None
    for w in caught:
        warnings.warn(f"{key}.{w.message}", mazars.MazarsRangeWarning, stacklevel=3)
    return params


def _check_support(s: Support, key: str, dim: int) -> None:
    if bool(s.group) == bool(s.point):
        raise SceneError(key, "give exactly one of group or point")
    if s.point and len(s.point) != dim:
        raise SceneError(f"{key}.point", f"expected {dim} coordinates, got {len(s.point)}")
    if not s.fix:
        raise SceneError(f"{key}.fix", "list at least one component")
    for i, c in enumerate(s.fix):
        _one_of(f"{key}.fix[{i}]", c, COMPONENTS[:dim])
    if s.ramp and (len(s.ramp) != 2 or not 0 <= s.ramp[0] < s.ramp[1] <= 1):
        raise SceneError(f"{key}.ramp", "expected [start, end] load factors with "
                                        f"0 <= start < end <= 1, got {list(s.ramp)}")


def _check_loading(lo: Loading, dim: int) -> None:
    _one_of("loading.kind", lo.kind, LOAD_KINDS)
    _one_of("loading.component", lo.component, COMPONENTS[:dim])
    if lo.steps < 1:
        raise SceneError("loading.steps", f"must be >= 1, got {lo.steps}")
    if lo.value == 0 and lo.kind != "none":
        raise SceneError("loading.value", "must be non-zero")
    if not 0 < lo.ramp_to <= 1:
        raise SceneError("loading.ramp_to", f"must be in (0, 1], got {_show(lo.ramp_to)}")


def _check_default_loading(data: dict, loading: Loading, contacts: tuple) -> None:
    """A scene without ``[loading]`` gets the default displacement of ``top``: refuse it
    where ``top`` is a contact boundary (a punch scene that forgot ``kind = "none"``)."""
    if "loading" in data:
        return
    for c in contacts:
        if loading.group in (c.slave, c.master):
            raise SceneError("loading", f"no [loading] section, and the default (a "
                                        f"displacement of {_show(loading.group)}) would act on a "
                                        "contact boundary; "
                                        "give [loading] kind = \"none\" to load by obstacles "
                                        "and supports alone")


SCHEMES = ("staggered", "newton", "implex", "auto")


def _resolve_scheme(solver: Solver, model: Model, control: bool) -> Solver:
    """``scheme = "auto"``: the scheme that the stability map (docs/stability.md) shows
    passing for the model: Newton on (u, ε̄) with dissipation control past the peaks for the
    gradient model; IMPL-EX for the local model (whose Newton cycles among points held at
    the kinks of its point law, and whose staggered loop stops where its damage band has
    no fixed point at the step's load: the local punch, section 15); the staggered loop for
    the integral model and under indirect control, which needs it."""
    if solver.scheme != "auto":
        return solver
    if control or model.regularisation == "integral":
        return dataclasses.replace(solver, scheme="staggered")
    return dataclasses.replace(solver, scheme="newton" if model.regularisation == "gradient"
                               else "implex")


def _check_solver(s: Solver) -> None:
    _one_of("solver.linear_solver", s.linear_solver, LINEAR_SOLVERS)
    _one_of("solver.damage_acceleration", s.damage_acceleration, ("anderson", "none"))
    _one_of("solver.scheme", s.scheme, SCHEMES)
    for name in ("damage_tolerance", "residual_tolerance", "snes_rtol", "snes_atol"):
        _positive(f"solver.{name}", getattr(s, name))
    for name in ("max_staggered_iterations", "snes_max_it", "growth_iterations"):
        if getattr(s, name) < 1:
            raise SceneError(f"solver.{name}", f"must be >= 1, got {getattr(s, name)}")
    for name in ("max_step_cuts", "refactor_iterations"):
        if getattr(s, name) < 0:
            raise SceneError(f"solver.{name}", f"must be >= 0, got {getattr(s, name)}")
    if s.kept_rank < -1:
        raise SceneError("solver.kept_rank", f"must be >= 0 (or -1: automatic), got "
                                             f"{s.kept_rank}")
    _one_of("solver.path", s.path, ("auto", "load"))
    if s.max_steps < 1:
        raise SceneError("solver.max_steps", f"must be >= 1, got {s.max_steps}")
    if not 0 <= s.energy_tolerance < 1:
        raise SceneError("solver.energy_tolerance", f"must be in [0, 1) (a share of the "
                                                    f"work; 0: off), got {s.energy_tolerance}")
    _positive("solver.implex_tolerance", s.implex_tolerance)
    if not 0 <= s.kink_tolerance < 1:
        raise SceneError("solver.kink_tolerance", f"must be in [0, 1) (a damage), got "
                                                  f"{s.kink_tolerance}")
    if not s.max_wall_time >= 0:
        raise SceneError("solver.max_wall_time", f"must be >= 0 (s; 0: no limit), got "
                                                 f"{s.max_wall_time}")


CONTROL_KINDS = ("opening", "strain", "strain_increment")


def _check_control(c: Control, dim: int, loading: Loading, solver: Solver) -> None:
    _one_of("control.kind", c.kind, CONTROL_KINDS)
    if c.kind != "opening":
        if c.value <= 0:
            raise SceneError("control.value", f"must be > 0 for kind {_show(c.kind)}, "
                                              f"got {_show(c.value)}")
    elif len(c.points) != 2:
        raise SceneError("control.points", f"expected two points [[x1, y1], [x2, y2]], "
                                           f"got {len(c.points)}")
    for i, point in enumerate(c.points if c.kind == "opening" else ()):  # others ignore it
        if len(point) != dim:
            raise SceneError(f"control.points[{i}]",
                             f"expected {dim} coordinates, got {list(point)}")
    if c.kind == "opening" and c.points[0] == c.points[1]:
        raise SceneError("control.points", "the two points must differ")
    _one_of("control.component", c.component, COMPONENTS[:dim])
    if c.value == 0:
        raise SceneError("control.value", "must be non-zero (the final opening, m)")
    if c.steps < 1:
        raise SceneError("control.steps", f"must be >= 1, got {c.steps}")
    if not 0 <= c.min_load_fraction < 1:
        raise SceneError("control.min_load_fraction",
                         f"must be in [0, 1), got {_show(c.min_load_fraction)}")
    _positive("control.tolerance", c.tolerance)
    # The load factor is the unknown: a load held past ramp_to would not respond to it.
    if loading.ramp_to != 1:
        raise SceneError("control", "needs loading.ramp_to = 1 (a held load does not respond "
                                    "to the load factor)")
    if solver.scheme != "staggered":
        raise SceneError("control", "works with solver.scheme = 'staggered' only")


OBSTACLES = {"plane": ("point", "normal"), "circle": ("centre", "radius", "side")}
OBSTACLE_KEYS = {name for names in OBSTACLES.values() for name in names}
CONTACT_METHODS = ("penalty", "nitsche")
PROJECTIONS = ("mortar", "lumped_mortar", "nodal")


def _check_contact(c: Contact, key: str, dim: int) -> None:
    # The keys of the other obstacle kind (and theta for penalty) are ignored, not
    # rejected, so that --set can switch the obstacle or the method of a scene.
    if not c.slave:
        raise SceneError(f"{key}.slave", "give the facet group that touches the obstacle")
    if c.master:  # contact against a deformable body (contactdamage.pairing)
        if c.master == c.slave:
            raise SceneError(f"{key}.master", f"must differ from slave {_show(c.slave)} "
                                              "(a boundary does not contact itself)")
        _one_of(f"{key}.projection", c.projection, PROJECTIONS)
        _one_of(f"{key}.method", c.method, CONTACT_METHODS)
        _positive(f"{key}.gamma", c.gamma)
        if c.theta not in (1, 0, -1):
            raise SceneError(f"{key}.theta", f"must be 1, 0 or -1, got {c.theta}")
        _check_friction(c, key)
        return
    _one_of(f"{key}.obstacle", c.obstacle, tuple(OBSTACLES))
    vectors = ("point", "normal") if c.obstacle == "plane" else ("centre",)
    for name in vectors:
        if len(getattr(c, name)) != dim:
            raise SceneError(f"{key}.{name}",
                             f"expected {dim} coordinates, got {list(getattr(c, name))}")
    if c.obstacle == "plane" and math.hypot(*c.normal) == 0:
        raise SceneError(f"{key}.normal", "must be a non-zero vector")
    if c.obstacle == "circle":
        _positive(f"{key}.radius", c.radius)
        _one_of(f"{key}.side", c.side, ("outside", "inside"))
    if c.motion and len(c.motion) != dim:
        raise SceneError(f"{key}.motion", f"expected {dim} components, got {list(c.motion)}")
    _one_of(f"{key}.method", c.method, CONTACT_METHODS)
    _positive(f"{key}.gamma", c.gamma)
    if c.theta not in (1, 0, -1):  # checked even for penalty, which ignores it
        raise SceneError(f"{key}.theta", f"must be 1, 0 or -1, got {c.theta}")
    if not 0 <= c.motion_from < 1:
        raise SceneError(f"{key}.motion_from", f"must be in [0, 1), got {_show(c.motion_from)}")
    _check_friction(c, key)


def _check_friction(c: Contact, key: str) -> None:
    if c.friction < 0:
        raise SceneError(f"{key}.friction", f"must be >= 0, got {_show(c.friction)}")
    if not 0 <= c.friction_from < 1:
        raise SceneError(f"{key}.friction_from", f"must be in [0, 1), got {_show(c.friction_from)}")


def _check_output(o: Output) -> None:
    if o.every < 1:
        raise SceneError("output.every", f"must be >= 1, got {o.every}")
    if o.profile and len(o.profile) != 4:
        raise SceneError("output.profile", f"expected [x0, y0, x1, y1], got {list(o.profile)}")
    if o.profile_points < 2:
        raise SceneError("output.profile_points", f"must be >= 2, got {o.profile_points}")


def moving_contacts(scene: Scene) -> list[int]:
    """The ``[[contact]]`` indices of the obstacles that move (a non-zero ``motion``)."""
    return [i for i, c in enumerate(scene.contacts) if any(c.motion)]


def _check_force_curve(o: Output, contacts: tuple[Contact, ...]) -> None:
    """``output.force``: ``"load"`` or ``"contact.<i>"`` for an entry of ``[[contact]]``."""
    if o.force == "load":
        return
    head, _, index = o.force.partition(".")
    if head != "contact" or not index.isdigit():
        raise SceneError("output.force", f"expected \"load\" or \"contact.<i>\" (the i-th "
                                         f"[[contact]] entry, from 0), got {_show(o.force)}")
    if int(index) >= len(contacts):
        raise SceneError("output.force", f"{_show(o.force)}: the scene has {len(contacts)} "
                                         f"[[contact]] entr{'y' if len(contacts) == 1 else 'ies'}")


ARRAY_SECTIONS = ("supports", "contact")  # arrays of tables

SECTIONS = ("name", "description", "geometry", "model", "materials", "supports", "loading",
            "solver", "output", "contact", "control")


def scene_from_dict(data: dict, base: Path | None = None) -> Scene:
    """Validate a parsed scene table.

    Args:
        data: The TOML document as a dict.
        base: Folder that relative paths (``geometry.path``) are resolved against.

    Raises:
        SceneError: The first problem found.
    """
    for name in data:
        if name not in SECTIONS:
            raise SceneError(name, f"unknown section (expected one of {', '.join(SECTIONS)})")
    name = data.get("name", "scene")
    description = data.get("description", "")
    _check_type("name", name, str)
    _check_name(name)
    _check_type("description", description, str)
    geometry = _check_geometry(_build(Geometry, data.get("geometry", {}), "geometry"), base)
    model = _build(Model, data.get("model", {}), "model")
    _check_model(model)
    dim = 3 if model.hypothesis == "3d" else 2
    if dim == 3:
        raise SceneError("model.hypothesis", "'3d' is not available yet")

    materials_table = data.get("materials")
    if not isinstance(materials_table, dict) or not materials_table:
        raise SceneError("materials", "give one [materials.<body>] table per body")
    materials = {body: _build_material(t, f"materials.{body}")
                 for body, t in materials_table.items()}

    supports = _build_array(Support, data.get("supports", []), "supports", _check_support, dim)

    loading = _build(Loading, data.get("loading", {}), "loading")
    _check_loading(loading, dim)
    solver = _build(Solver, data.get("solver", {}), "solver")
    _check_solver(solver)
    solver = _resolve_scheme(solver, model, "control" in data)
    if solver.scheme == "newton" and model.regularisation == "integral":
        raise SceneError("solver.scheme", "'newton' is for the local and gradient models; "
                                          "the integral model uses 'staggered'")
    output = _build(Output, data.get("output", {}), "output")
    _check_output(output)
    contact_tables = data.get("contact", [])
    for i, table in enumerate(contact_tables if isinstance(contact_tables, list) else []):
        if isinstance(table, dict) and "obstacle" in table and table.get("master"):
            raise SceneError(f"contact[{i}]", "give exactly one of obstacle (rigid) and master "
                                              "(a facet group of another body)")
    contacts = _build_array(Contact, contact_tables, "contact", _check_contact, dim)
    _check_default_loading(data, loading, contacts)
    _check_force_curve(output, contacts)
    control = None
    if "control" in data:
        control = _build(Control, data["control"], "control")
        _check_control(control, dim, loading, solver)
    return Scene(name=name, description=description, geometry=geometry, model=model,
                 materials=materials, supports=supports, loading=loading,
                 solver=solver, output=output, contacts=contacts, control=control,
                 source=data)


MAX_NAME_CHARS = 100


def _check_name(name: str) -> None:
    """The name is the default results folder (``results/<name>``) and mesh file name."""
    if not name.strip() or name in (".", ".."):
        raise SceneError("name", f"must name a folder, got {_show(name)}")
    if len(name) > MAX_NAME_CHARS:
        raise SceneError("name", f"must be at most {MAX_NAME_CHARS} characters (it names the "
                                 f"results folder), got {len(name)}")
    bad = sorted({c for c in name if c in "/\\" or not c.isprintable()})
    if bad:
        raise SceneError("name", f"must not contain {_show(''.join(bad))} (it names the "
                                 "results folder)")


def _build_array(cls, entries: Any, key: str, check, dim: int) -> tuple:
    """Build and check each table of an array of tables ``[[key]]``."""
    if not isinstance(entries, list):
        raise SceneError(key, f"expected an array of tables [[{key}]]")
    built = []
    for i, table in enumerate(entries):
        entry = _build(cls, table, f"{key}[{i}]")
        check(entry, f"{key}[{i}]", dim)
        built.append(entry)
    return tuple(built)


# --- files, built-ins and overrides -------------------------------------------------------


def builtin_scenes() -> dict[str, str]:
    """Built-in scene names mapped to their one-line descriptions."""
    folder = resources.files("contactdamage") / "scenes"
    out = {}
    for entry in sorted(folder.iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text())
            out[entry.name[:-5]] = data.get("description", "")
    return out


def read_scene_table(spec: str) -> tuple[dict, Path | None]:
    """Parse a scene file path or a built-in name into a TOML table.

    An existing file is read; otherwise a plain name (no folder, no ``.toml``) is a
    built-in scene, even where a folder of that name exists here (the folder is not a
    scene). A file named like a built-in scene is read, with a warning saying so.

    Returns:
        The table and the folder relative paths in it refer to.
    """
    path = Path(spec)
    folder = resources.files("contactdamage") / "scenes"
    plain = bool(spec) and Path(spec).name == spec and spec not in (".", "..") \
        and path.suffix != ".toml" and "\\" not in spec
    builtin = folder / f"{spec}.toml" if plain else None
    if path.is_file():
        if builtin is not None and builtin.is_file():
            warnings.warn(f"scene: {spec!r} is both a file here and a built-in scene; reading "
                          f"the file (give ./{spec} to say so, or move it)", stacklevel=2)
        text, base = _read_text(path, spec), path.parent
    elif builtin is not None and builtin.is_file():
        text, base = builtin.read_text(), Path.cwd()
    elif path.is_dir():
        raise SceneError("scene", f"{_show(spec)} is a folder, not a scene file")
    elif path.suffix == ".toml" or not plain or path.exists():
        raise SceneError("scene", f"no such file: {_show(spec)}")
    else:
        names = ", ".join(builtin_scenes())
        raise SceneError("scene", f"unknown built-in scene {_show(spec)} "
                                  f"(expected one of {names})")
    try:
        return tomllib.loads(text), base
    except tomllib.TOMLDecodeError as err:
        raise SceneError("scene", f"malformed TOML in {spec}: {err}") from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise SceneError("scene", f"bad value in {spec}: {err}") from None


def _read_text(path: Path, spec: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise SceneError("scene", f"{spec} is not UTF-8 text (byte {err.start}: "
                                  f"{err.reason})") from None
    except OSError as err:
        raise SceneError("scene", f"cannot read {spec}: {err.strerror or err}") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``KEY=VALUE`` into a key path and a TOML-typed value (bare words are strings)."""
    if "=" not in text:
        raise SceneError("--set", f"expected KEY=VALUE, got {_show(text)}")
    key, raw = (s.strip() for s in text.split("=", 1))
    if not key or any(not part for part in key.split(".")):
        raise SceneError("--set", f"bad key {_show(key)}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise SceneError(key, f"bad value given with --set: {err}") from None
    return key.split("."), value


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Return a copy of ``data`` with ``--set KEY=VALUE`` overrides applied.

    A key must name an existing section; array entries are addressed by index,
    e.g. ``supports.0.fix=["x"]``, and the index one past the last entry appends one
    (``contact.2.slave="top"`` on a scene with two contacts adds a third). Unknown keys are
    caught by the validation that follows.
    """
    import copy

    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        if parts[0] not in SECTIONS:
            raise SceneError(".".join(parts), "unknown key given with --set")
        node: Any = data
        for i, part in enumerate(parts[:-1]):
            if isinstance(node, list):
                if not part.isdigit() or int(part) > len(node):
                    raise SceneError(".".join(parts), f"no such array entry given with --set "
                                                      f"(there are {len(node)}; index "
                                                      f"{len(node)} adds one)")
                if int(part) == len(node):
                    node.append({})
                node = node[int(part)]
            elif i == 0 and part in ARRAY_SECTIONS:
                node = node.setdefault(part, [])
            else:
                node = node.setdefault(part, {})
            if not isinstance(node, (dict, list)):
                raise SceneError(".".join(parts[: i + 1]), "is not a table")
        if isinstance(node, list):
            raise SceneError(".".join(parts), "cannot replace a whole array entry with --set")
        node[parts[-1]] = value
    return data


def load_scene(spec: str, overrides: list[str] | None = None) -> Scene:
    """Read, override and validate a scene.

    Args:
        spec: A ``.toml`` path or a built-in scene name.
        overrides: ``KEY=VALUE`` strings, applied before validation.
    """
    data, base = read_scene_table(spec)
    return scene_from_dict(apply_overrides(data, overrides or []), base)


def to_toml(data: Any, prefix: str = "") -> str:
    """Write a scene table back as TOML (tables, arrays of tables, scalars, lists)."""
    lines: list[str] = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, (dict, list))
               or (isinstance(v, list) and not any(isinstance(x, dict) for x in v))}
    for key, value in scalars.items():
        lines.append(f"{key} = {_toml_value(value)}")
    for key, value in data.items():
        if isinstance(value, dict):
            name = f"{prefix}{key}"
            lines.append(f"\n[{name}]")
            lines.append(to_toml(value, prefix=f"{name}."))
        elif isinstance(value, list) and any(isinstance(x, dict) for x in value):
            for entry in value:
                lines.append(f"\n[[{prefix}{key}]]")
                lines.append(to_toml(entry, prefix=f"{prefix}{key}."))
    return "\n".join(line for line in lines if line != "")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")  # pragma: no cover


def resolved_table(scene: Scene) -> dict:
    """The scene with every default filled in, as a TOML-ready table."""
    def clean(obj):
        return {k: (list(v) if isinstance(v, tuple) else v)
                for k, v in dataclasses.asdict(obj).items()}
    def material(p):
        if isinstance(p, ElasticParameters):
            return {"elastic": True, "E": p.E, "nu": p.nu}
        return clean(p)

    def contact(c: Contact) -> dict:
        unused = OBSTACLE_KEYS - set(OBSTACLES[c.obstacle])
        if c.master:
            unused = OBSTACLE_KEYS | {"obstacle", "side", "motion"}
            if c.method == "penalty":
                unused = unused | {"theta"}
        else:
            unused = unused | {"master", "projection"}
        return {k: v for k, v in clean(c).items() if k not in unused}

    table = {
        "name": scene.name,
        "description": scene.description,
        "geometry": clean(scene.geometry),
        "model": clean(scene.model),
        "materials": {b: material(p) for b, p in scene.materials.items()},
        "supports": [{k: v for k, v in clean(s).items() if v not in ("", [])}
                     for s in scene.supports],
        "loading": clean(scene.loading),
        "solver": clean(scene.solver),
        "output": {k: v for k, v in clean(scene.output).items() if v != []},
    }
    if scene.contacts:
        table["contact"] = [contact(c) for c in scene.contacts]
    if scene.control is not None:
        table["control"] = {k: ([list(p) for p in v] if k == "points" else v)
                            for k, v in clean(scene.control).items()}
    return table
