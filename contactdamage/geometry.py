"""Meshes of the scenes: gmsh builders and ``.msh`` files, turned into DOLFINx meshes.

Every builder names its physical groups: cell groups are bodies (the keys of the scene's
``[materials]``), facet groups are boundaries that supports, loads and contact pairs refer to.
The gmsh model is built on rank 0 only and distributed by ``gmshio.model_to_mesh`` (through
:mod:`compat`). A built-in mesh of :data:`CACHE_MIN_NODES` nodes or more is kept in a cache
(a binary ``.msh`` per geometry; the environment variable ``CONTACTDAMAGE_MESH_CACHE`` names
the folder, ``off`` turns it off): gmsh takes about a minute to mesh Hertz at 1.25e6 dofs
and 0.14 s to read it back, the same nodes and cells to the bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage import compat
from contactdamage.scene import Geometry, SceneError


@dataclass
class MeshData:
    """A DOLFINx mesh with its tags and the names of its physical groups.

    Attributes:
        mesh: The distributed mesh.
        cell_tags: Body tags of the cells.
        facet_tags: Boundary tags of the facets.
        bodies: Body name -> cell tag value.
        boundaries: Boundary name -> facet tag value.
        cached: The cache file the mesh was read from (None: built, or a scene's file).
    """

    mesh: object
    cell_tags: object
    facet_tags: object
    bodies: dict[str, int]
    boundaries: dict[str, int]
    cached: Path | None = None


def _physical_group(gmsh, dim: int, entities: list[int], tag: int, name: str) -> None:
    """Add a named physical group (gmsh 4.8 has no ``name`` argument)."""
    gmsh.model.addPhysicalGroup(dim, entities, tag)
    gmsh.model.setPhysicalName(dim, tag, name)


def _generate_from_size_field(gmsh, cell: str) -> None:
    """Mesh in 2D with sizes from the background field only (quadrilaterals recombined)."""
    for name in ("MeshSizeExtendFromBoundary", "MeshSizeFromPoints", "MeshSizeFromCurvature"):
        gmsh.option.setNumber(f"Mesh.{name}", 0)
    if cell == "quadrilateral":
        gmsh.option.setNumber("Mesh.RecombineAll", 1)
    gmsh.model.mesh.generate(2)


# gmsh's arrangement of a transfinite triangle surface: its "Left" cuts each grid rectangle
# along the diagonal from the lower right to the upper left (it leans left, slope < 0) when
# the corners are given counter-clockwise from the lower left, as _corners does.
ARRANGEMENTS = {"left": "Left", "right": "Right", "alternate": "Alternate"}


def _corners(gmsh, surface: int) -> list[int]:
    """The 4 corner points of a rectangle, counter-clockwise from the lower left.

    gmsh's diagonal direction follows the order of the corners, so fix it rather than
    depend on how the kernel numbered the points.
    """
    points = [tag for _, tag in gmsh.model.getBoundary([(2, surface)], recursive=True)]
    xy = {tag: gmsh.model.getValue(0, tag, [])[:2] for tag in points}
    xs = [p[0] for p in xy.values()]
    ys = [p[1] for p in xy.values()]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)

    def nearest(x, y):
        return min(xy, key=lambda t: (xy[t][0] - x) ** 2 + (xy[t][1] - y) ** 2)

    return [nearest(x0, y0), nearest(x1, y0), nearest(x1, y1), nearest(x0, y1)]


def _block(gmsh, g: Geometry) -> None:
    """Rectangle [0, width] x [0, height]: body ``block``; facets bottom, right, top, left."""
    occ = gmsh.model.occ
    surface = occ.addRectangle(0.0, 0.0, 0.0, g.width, g.height)
    occ.synchronize()
    edges = {}
    for dim, tag in gmsh.model.getBoundary([(2, surface)], oriented=False):
        x, y, _ = gmsh.model.occ.getCenterOfMass(dim, tag)
        if abs(y) < 1e-12 * g.height:
            edges["bottom"] = tag
        elif abs(y - g.height) < 1e-12 * g.height:
            edges["top"] = tag
        elif abs(x) < 1e-12 * g.width:
            edges["left"] = tag
        else:
            edges["right"] = tag
    _physical_group(gmsh, 2, [surface], 1, "block")
    for i, name in enumerate(("bottom", "right", "top", "left"), start=1):
        _physical_group(gmsh, 1, [edges[name]], i, name)
    if g.cell == "quadrilateral" or g.diagonal:
        nx = max(1, round(g.width / g.mesh_size))
        ny = max(1, round(g.height / g.mesh_size))
        for name in ("bottom", "top"):
            gmsh.model.mesh.setTransfiniteCurve(edges[name], nx + 1)
        for name in ("left", "right"):
            gmsh.model.mesh.setTransfiniteCurve(edges[name], ny + 1)
        if g.diagonal:  # structured triangles: each grid rectangle cut along one diagonal
            gmsh.model.mesh.setTransfiniteSurface(surface, ARRANGEMENTS[g.diagonal],
                                                  _corners(gmsh, surface))
        else:
            gmsh.model.mesh.setTransfiniteSurface(surface)
            gmsh.model.mesh.setRecombine(2, surface)
    else:
        gmsh.option.setNumber("Mesh.MeshSizeMin", g.mesh_size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", g.mesh_size)
    gmsh.model.mesh.generate(2)


def _notched_bar(gmsh, g: Geometry) -> None:
    """Bar [0, width] x [0, height] with a rectangular notch at mid-length in the bottom edge.

    Body ``bar``; facets ``left``, ``right`` (the loaded ends), ``boundary`` (the rest).
    The mesh has size ``mesh_size`` in the band ``|x - width/2| <= band_width`` and
    ``coarse_size`` outside it (both ``mesh_size`` when ``band_width`` is 0).
    """
    occ = gmsh.model.occ
    bar = occ.addRectangle(0.0, 0.0, 0.0, g.width, g.height)
    notch = occ.addRectangle(0.5 * (g.width - g.notch_width), 0.0, 0.0, g.notch_width,
                             g.notch_depth)
    occ.cut([(2, bar)], [(2, notch)])
    occ.synchronize()
    surface = gmsh.model.getEntities(2)[0][1]
    ends = {"left": [], "right": [], "boundary": []}
    for dim, tag in gmsh.model.getBoundary([(2, surface)], oriented=False):
        x, y, _ = occ.getCenterOfMass(dim, abs(tag))
        xmin, _, _, xmax, _, _ = gmsh.model.getBoundingBox(dim, abs(tag))
        if xmax - xmin < 1e-3 * g.width and abs(x) < 1e-3 * g.width:
            ends["left"].append(abs(tag))
        elif xmax - xmin < 1e-3 * g.width and abs(x - g.width) < 1e-3 * g.width:
            ends["right"].append(abs(tag))
        else:
            ends["boundary"].append(abs(tag))
    _physical_group(gmsh, 2, [surface], 1, "bar")
    for i, name in enumerate(("left", "right", "boundary"), start=1):
        _physical_group(gmsh, 1, ends[name], i, name)
    coarse = g.coarse_size if g.band_width > 0 else g.mesh_size
    field = gmsh.model.mesh.field
    box = field.add("Box")
    field.setNumber(box, "VIn", g.mesh_size)
    field.setNumber(box, "VOut", max(coarse, g.mesh_size))
    field.setNumber(box, "XMin", 0.5 * g.width - (g.band_width or g.width))
    field.setNumber(box, "XMax", 0.5 * g.width + (g.band_width or g.width))
    field.setNumber(box, "YMin", -1.0)
    field.setNumber(box, "YMax", g.height + 1.0)
    field.setAsBackgroundMesh(box)
    _generate_from_size_field(gmsh, g.cell)


def _disk(occ, r: float, half: bool, split_at: float = 0.0):
    """The cylinder of the contact scenes: centre (0, r), touching y = 0 at the origin.

    The quarter disk ``x >= 0, y <= r`` (facets ``contact``: the arc, ``top``: the cut
    y = r, ``symmetry``: x = 0) or, with ``half``, the half disk ``y <= r`` (``contact``
    the whole arc, ``top`` the cut). With ``split_at = b > 0`` (quarter disk) the arc is
    split at x = b: ``contact`` is the part below, ``free`` the rest.

    Returns:
        ``(surface, groups, bottom)``: the surface tag, ``(name, curves)`` of its facet
        groups, and the tag of its lowest point (the refinement centre).
    """
    bottom, centre, right = (occ.addPoint(0.0, 0.0, 0.0), occ.addPoint(0.0, r, 0.0),
                             occ.addPoint(r, r, 0.0))
    if half:
        left = occ.addPoint(-r, r, 0.0)
        arcs = [occ.addCircleArc(left, centre, bottom), occ.addCircleArc(bottom, centre, right)]
        top = occ.addLine(right, left)
        surface = occ.addPlaneSurface([occ.addCurveLoop([*arcs, top])])
        return surface, (("contact", arcs), ("top", [top])), bottom
    if split_at > 0:
        edge = occ.addPoint(split_at, r - np.sqrt(r * r - split_at * split_at), 0.0)
        arcs = [occ.addCircleArc(bottom, centre, edge), occ.addCircleArc(edge, centre, right)]
        arc_groups = (("contact", arcs[:1]), ("free", arcs[1:]))
    else:
        arcs = [occ.addCircleArc(bottom, centre, right)]
        arc_groups = (("contact", arcs),)
    top = occ.addLine(right, centre)
    symmetry = occ.addLine(centre, bottom)
    surface = occ.addPlaneSurface([occ.addCurveLoop([*arcs, top, symmetry])])
    return surface, arc_groups + (("top", [top]), ("symmetry", [symmetry])), bottom


def _hertz(gmsh, g: Geometry) -> None:
    """Quarter disk of radius ``radius`` resting on its lowest point, for Hertz contact.

    The centre is at (0, radius) and the lowest point at the origin; the flat cut
    y = radius is on top and the vertical symmetry plane x = 0 on the left, so the full
    cylinder is the mirror image. Body ``cylinder``; facets ``contact`` (the arc),
    ``top`` (the flat cut) and ``symmetry`` (x = 0). The element size is ``fine_size``
    within ``fine_radius`` of the contact point and grows linearly (slope 1/3) to
    ``mesh_size``.

    With ``half_disk = true`` both sides of the contact point are meshed (the half disk
    ``y <= radius``, for tangential loads, which break the symmetry): ``contact`` is then
    the whole arc, ``top`` the flat cut from ``-radius`` to ``radius``, and there is no
    ``symmetry`` group.

    With ``strip_width > 0`` (the quarter disk only) a bearing strip is meshed apart under
    the contact point: body ``strip``, the rectangle ``[0, strip_width / 2] x
    [-strip_thickness, 0]`` (half of it: the quarter model), with facets ``strip_top``,
    ``strip_bottom``, ``strip_side`` and ``strip_symmetry`` (x = 0). The arc is split where
    the strip ends: ``contact`` is the part over the strip, ``free`` the rest.
    """
    occ = gmsh.model.occ
    b = 0.5 * g.strip_width  # the quarter model's half of the strip
    surface, groups, bottom = _disk(occ, g.radius, g.half_disk, split_at=b)
    if g.strip_width > 0:
        t = g.strip_thickness
        s = [occ.addPoint(0.0, 0.0, 0.0), occ.addPoint(0.0, -t, 0.0), occ.addPoint(b, -t, 0.0),
             occ.addPoint(b, 0.0, 0.0)]
        sides = [occ.addLine(s[i], s[(i + 1) % 4]) for i in range(4)]
        strip = occ.addPlaneSurface([occ.addCurveLoop(sides)])
        groups += (("strip_symmetry", sides[:1]), ("strip_bottom", sides[1:2]),
                   ("strip_side", sides[2:3]), ("strip_top", sides[3:]))
    occ.synchronize()
    _physical_group(gmsh, 2, [surface], 1, "cylinder")
    if g.strip_width > 0:
        _physical_group(gmsh, 2, [strip], 2, "strip")
    for i, (name, curves) in enumerate(groups, start=1):
        _physical_group(gmsh, 1, curves, i, name)
    field = gmsh.model.mesh.field
    distance = field.add("Distance")
    field.setNumbers(distance, "PointsList", [bottom])
    threshold = field.add("Threshold")
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", min(g.fine_size, g.mesh_size))
    field.setNumber(threshold, "SizeMax", g.mesh_size)
    field.setNumber(threshold, "DistMin", g.fine_radius)
    field.setNumber(threshold, "DistMax", g.fine_radius + 3 * max(g.mesh_size - g.fine_size, 0))
    field.setAsBackgroundMesh(threshold)
    _generate_from_size_field(gmsh, g.cell)


def _cylinder_on_block(gmsh, g: Geometry) -> None:
    """The quarter disk of :func:`_hertz` resting on a block, meshed apart (no shared node).

    Quarter disk of radius ``radius``, centre (0, radius), touching y = 0 at the origin;
    block ``[0, width] x [-height, 0]`` below it. Bodies ``cylinder`` and ``block``; facets
    ``contact`` (the arc), ``top`` (the flat cut y = radius), ``symmetry`` (the cylinder's
    x = 0 face), ``block_top``, ``block_symmetry`` (the block's x = 0 face),
    ``block_right`` and ``block_bottom``. Both bodies have the element size ``fine_size``
    within ``fine_radius`` of the origin, growing linearly (slope 1/3) to ``mesh_size`` in
    the cylinder and to ``coarse_size`` (at least ``mesh_size``) in the block.

    With ``half_disk = true`` (tangential loads): the half disk ``y <= radius`` on the block
    ``[-width, width] x [-height, 0]``; ``contact`` is the whole arc, ``top`` the flat cut,
    the block's left side is ``block_left`` and there are no symmetry groups.
    """
    occ = gmsh.model.occ
    r, w, h = g.radius, g.width, g.height
    cylinder, cylinder_groups, bottom = _disk(occ, r, g.half_disk)
    x0 = -w if g.half_disk else 0.0
    # The block has its own points at the origin: no fragment, so the bodies stay apart.
    b = [occ.addPoint(x0, 0.0, 0.0), occ.addPoint(x0, -h, 0.0), occ.addPoint(w, -h, 0.0),
         occ.addPoint(w, 0.0, 0.0)]
    sides = [occ.addLine(b[i], b[(i + 1) % 4]) for i in range(4)]
    if g.half_disk:  # the top's middle point, at the cylinder's contact point
        mid = occ.addPoint(0.0, 0.0, 0.0)
        sides[3:] = [occ.addLine(b[3], mid), occ.addLine(mid, b[0])]
    block = occ.addPlaneSurface([occ.addCurveLoop(sides)])
    occ.synchronize()
    _physical_group(gmsh, 2, [cylinder], 1, "cylinder")
    _physical_group(gmsh, 2, [block], 2, "block")
    block_groups = ((("block_left" if g.half_disk else "block_symmetry"), sides[:1]),
                    ("block_bottom", sides[1:2]), ("block_right", sides[2:3]),
                    ("block_top", sides[3:]))
    for i, (name, curves) in enumerate(cylinder_groups + block_groups, start=1):
        _physical_group(gmsh, 1, curves, i, name)
    if g.half_disk:
        b[0] = mid  # the refinement centre below
    field = gmsh.model.mesh.field
    distance = field.add("Distance")
    field.setNumbers(distance, "PointsList", [bottom, b[0]])
    fine = min(g.fine_size, g.mesh_size)
    coarse = max(g.coarse_size, g.mesh_size)
    threshold = field.add("Threshold")
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", fine)
    field.setNumber(threshold, "SizeMax", coarse)
    field.setNumber(threshold, "DistMin", g.fine_radius)
    field.setNumber(threshold, "DistMax", g.fine_radius + 3 * (coarse - fine))
    cap = field.add("Box")  # at most mesh_size in the cylinder (y >= 0)
    field.setNumber(cap, "VIn", g.mesh_size)
    field.setNumber(cap, "VOut", coarse)
    field.setNumber(cap, "XMin", -1.0 - r)
    field.setNumber(cap, "XMax", 2.0 * r + 1.0)
    field.setNumber(cap, "YMin", 0.5 * fine)  # the block (y <= 0) is not capped
    field.setNumber(cap, "YMax", 2.0 * r + 1.0)
    smallest = field.add("Min")
    field.setNumbers(smallest, "FieldsList", [threshold, cap])
    field.setAsBackgroundMesh(smallest)
    _generate_from_size_field(gmsh, g.cell)


def _two_blocks(gmsh, g: Geometry) -> None:
    """Two stacked rectangles meshed apart: they share no node, even where they touch.

    Lower block ``[0, width] x [0, height]``, upper block ``[upper_offset, upper_offset +
    upper_width] x [height, height + upper_height]`` (``upper_width`` and ``upper_height``
    default to the lower block's). Bodies ``lower`` and ``upper``; facets ``bottom``,
    ``lower_left``, ``lower_right``, ``lower_top`` (the part of the lower block's top under
    the upper block), ``lower_free`` (the rest of it, if any), ``upper_bottom``,
    ``upper_left``, ``upper_right``, ``top``. The interface is divided uniformly into
    ``lower_divisions`` facets on the lower side (default ``upper_width / mesh_size``) and
    ``upper_divisions`` on the upper side: the same number for ``interface = "matched"``
    (coincident nodes), ``ceil(1.3 n)`` by default for ``"nonmatching"``.

    With ``diagonal`` each block is a structured triangle grid (``round(height /
    mesh_size)`` rows; the interface's divisions across, the lower block's free top keeping
    the interface spacing) whose diagonals all lean the given way.
    """
    geo = gmsh.model.geo
    w1, h1 = g.width, g.height
    w2, h2 = g.upper_width or g.width, g.upper_height or g.height
    x0 = g.upper_offset
    n1 = g.lower_divisions or max(1, round(w2 / g.mesh_size))
    if g.interface == "matched":
        n2 = n1
    else:
        n2 = g.upper_divisions or int(np.ceil(1.3 * n1))
    size = g.mesh_size

    def point(x, y):
        return geo.addPoint(x, y, 0.0, size)

    # Lower block, counter-clockwise; its top split where the upper block's corners rest.
    corners = [(0.0, 0.0), (w1, 0.0), (w1, h1)]
    tops = [x for x in (x0 + w2, x0) if 1e-12 * w1 < x < w1 * (1 - 1e-12)]
    corners += [(x, h1) for x in tops] + [(0.0, h1)]
    pts = [point(*c) for c in corners]
    lines = [geo.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
    lower = geo.addPlaneSurface([geo.addCurveLoop(lines)])
    groups = {"bottom": [lines[0]], "lower_right": [lines[1]], "lower_left": [lines[-1]],
              "lower_top": [], "lower_free": []}
    for line, (a, b) in zip(lines[2:-1], zip(corners[2:-1], corners[3:], strict=True),
                            strict=True):
        mid = 0.5 * (a[0] + b[0])
        groups["lower_top" if x0 < mid < x0 + w2 else "lower_free"].append(line)
    # Upper block.
    q = [point(x0, h1), point(x0 + w2, h1), point(x0 + w2, h1 + h2), point(x0, h1 + h2)]
    ul = [geo.addLine(q[i], q[(i + 1) % 4]) for i in range(4)]
    upper = geo.addPlaneSurface([geo.addCurveLoop(ul)])
    groups.update({"upper_bottom": [ul[0]], "upper_right": [ul[1]], "top": [ul[2]],
                   "upper_left": [ul[3]]})
    geo.synchronize()
    mesh = gmsh.model.mesh
    mesh.setTransfiniteCurve(groups["lower_top"][0], n1 + 1)
    mesh.setTransfiniteCurve(ul[0], n2 + 1)
    structured = g.cell == "quadrilateral" and not tops
    if g.diagonal:  # one transfinite triangle grid per block, diagonals leaning one way
        m1, m2 = max(1, round(h1 / size)), max(1, round(h2 / size))
        # The lower top's free parts keep the interface's spacing, so the bottom gets the
        # sum of the top's divisions and the grid is (nearly) uniform in x.
        spacing = w2 / n1
        bottom = 0
        for line, (a, b) in zip(lines[2:-1], zip(corners[2:-1], corners[3:], strict=True),
                                strict=True):
            n = n1 if line == groups["lower_top"][0] else max(1, round(abs(b[0] - a[0]) / spacing))
            mesh.setTransfiniteCurve(line, n + 1)
            bottom += n
        mesh.setTransfiniteCurve(lines[0], bottom + 1)
        mesh.setTransfiniteCurve(ul[2], n2 + 1)
        for line, m in ((lines[1], m1), (lines[-1], m1), (ul[1], m2), (ul[3], m2)):
            mesh.setTransfiniteCurve(line, m + 1)
        # Explicit corners: the lower block has more than 4 points when its top is split.
        mesh.setTransfiniteSurface(lower, ARRANGEMENTS[g.diagonal],
                                   [pts[0], pts[1], pts[2], pts[-1]])
        mesh.setTransfiniteSurface(upper, ARRANGEMENTS[g.diagonal], q)
    elif structured:  # one transfinite quadrilateral grid per block
        m1, m2 = max(1, round(h1 / size)), max(1, round(h2 / size))
        mesh.setTransfiniteCurve(lines[0], n1 + 1)
        mesh.setTransfiniteCurve(ul[2], n2 + 1)
        for line, m in ((lines[1], m1), (lines[-1], m1), (ul[1], m2), (ul[3], m2)):
            mesh.setTransfiniteCurve(line, m + 1)
        for surface in (lower, upper):
            mesh.setTransfiniteSurface(surface)
            mesh.setRecombine(2, surface)
    _physical_group(gmsh, 2, [lower], 1, "lower")
    _physical_group(gmsh, 2, [upper], 2, "upper")
    tag = 1
    for name, curves in groups.items():
        if curves:
            _physical_group(gmsh, 1, curves, tag, name)
            tag += 1
    gmsh.model.mesh.generate(2)


BUILDERS = {"block": _block, "notched_bar": _notched_bar, "hertz": _hertz,
            "cylinder_on_block": _cylinder_on_block, "two_blocks": _two_blocks}


def _physical_names(gmsh) -> tuple[dict[str, int], dict[str, int]]:
    bodies, boundaries = {}, {}
    top = gmsh.model.getDimension()
    for dim, tag in gmsh.model.getPhysicalGroups():
        name = gmsh.model.getPhysicalName(dim, tag) or str(tag)
        if dim == top:
            bodies[name] = tag
        elif dim == top - 1:
            boundaries[name] = tag
    return bodies, boundaries


# Built-in meshes with at least this many nodes are cached (about 9e4 dofs in 2D, where gmsh
# takes a few seconds); smaller ones are meshed again, faster than a file is looked up.
CACHE_MIN_NODES = 40_000
log = logging.getLogger(__name__)


def cache_path(g: Geometry) -> Path | None:
    """Where the built-in mesh of ``g`` is cached (None: the cache is off, or ``g`` reads a
    file). The name hashes every geometry field, the gmsh version and this module's source,
    so a change to any of them meshes anew."""
    import gmsh

    folder = os.environ.get("CONTACTDAMAGE_MESH_CACHE")
    if g.generator == "file" or (folder or "").lower() in ("off", "0", "false", "no"):
        return None
    if not folder:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        folder = Path(base) / "contactdamage" / "meshes"
    key = hashlib.sha256(json.dumps(dataclasses.asdict(g), sort_keys=True, default=str).encode())
    key.update(gmsh.__version__.encode())
    key.update(Path(__file__).read_bytes())
    return Path(folder) / f"{g.generator}-{key.hexdigest()[:24]}.msh"


def _build_or_read(gmsh, g: Geometry) -> Path | None:
    """The built-in mesh of ``g`` in the current gmsh model: read from the cache (returns
    its file), or built and, if large, written there (atomically: a killed run leaves no
    partial file in its place)."""
    path = cache_path(g)
    if path is not None and path.is_file():
        try:
            gmsh.open(str(path))
            log.info("mesh read from the cache: %s", path)
            return path
        except Exception:  # unreadable (another gmsh, a damaged file): mesh again, in a
            gmsh.finalize()  # fresh gmsh (a failed open leaves it unable to mesh)
            _start(gmsh)
    BUILDERS[g.generator](gmsh, g)
    if path is None or len(gmsh.model.mesh.getNodes()[0]) < CACHE_MIN_NODES:
        return None
    partial = path.with_name(f"{path.stem}.{os.getpid()}.partial.msh")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        gmsh.option.setNumber("Mesh.Binary", 1)  # coordinates to the bit
        gmsh.write(str(partial))
        os.replace(partial, path)
    except Exception as err:  # gmsh raises a bare Exception
        log.warning("mesh cache not written (%s): %s", path.parent, err)
        partial.unlink(missing_ok=True)
    finally:
        gmsh.option.setNumber("Mesh.Binary", 0)
    return None


def _start(gmsh) -> None:
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("scene")


def _generate(gmsh, g: Geometry):
    """Initialise gmsh and build (or open) the scene's model, meshed.

    Returns:
        ``(names, error, cached)``: the physical names (bodies, boundaries), or ``(None,
        (key, reason), None)`` for a SceneError; and the cache file the mesh was read from
        (or None). gmsh is left initialised either way.
    """
    _start(gmsh)
    try:
        cached = None
        if g.generator == "file":
            gmsh.open(g.path)
        else:
            cached = _build_or_read(gmsh, g)
        names = _physical_names(gmsh)
    except Exception as err:  # gmsh reports every failure as a bare Exception
        return None, ("geometry", f"gmsh failed: {err}"), None
    if not names[0]:
        return None, ("geometry.path", "the mesh has no physical group of cells (bodies)"), None
    return names, None, cached


def write_msh(g: Geometry, path: Path) -> None:
    """Write the scene's gmsh mesh, with its named groups, to a ``.msh`` file (format 4.1).

    The file reproduces the built-in mesh with ``geometry.generator = "file"``, and can be
    opened, inspected or edited in gmsh.

    Raises:
        SceneError: The mesh cannot be built.
    """
    import gmsh

    try:
        _, error, _ = _generate(gmsh, g)
        if error is None:
            path.parent.mkdir(parents=True, exist_ok=True)
            gmsh.write(str(path))
    finally:
        gmsh.finalize()
    if error is not None:
        raise SceneError(*error)


def check_names(scene) -> None:
    """What a run would find first about the scene's names and points, from the gmsh mesh
    alone (serially, no DOLFINx mesh): bodies without a material or materials without a
    body, missing boundary groups, support and control points that are no mesh vertex.

    Raises:
        SceneError: The first mismatch, with the key a run would report.
    """
    import gmsh

    try:
        names, error, _ = _generate(gmsh, scene.geometry)
        nodes = gmsh.model.mesh.getNodes()[1].reshape(-1, 3) if error is None else None
    finally:
        gmsh.finalize()
    if error is not None:
        raise SceneError(*error)
    bodies, boundaries = names
    for body in scene.materials:
        if body not in bodies:
            raise SceneError(f"materials.{body}", f"no such body in the mesh (bodies: "
                                                  f"{', '.join(bodies)})")
    for body in bodies:
        if body not in scene.materials:
            raise SceneError("materials", f"body {body!r} of the mesh has no material")
    groups = [(f"supports[{i}].group", s.group) for i, s in enumerate(scene.supports) if s.group]
    if scene.loading.kind != "none":
        groups.append(("loading.group", scene.loading.group))
    for i, c in enumerate(scene.contacts):
        groups += [(f"contact[{i}].slave", c.slave)] + ([(f"contact[{i}].master", c.master)]
                                                        if c.master else [])
    for key, group in groups:
        if group not in boundaries:
            raise SceneError(key, f"no such boundary group {group!r} "
                                  f"(groups: {', '.join(boundaries) or 'none'})")
    tol = 1e-8 * max(scene.geometry.width, scene.geometry.height)
    points = [(f"supports[{i}].point", s.point, False) for i, s in enumerate(scene.supports)
              if s.point]
    if scene.control is not None and scene.control.kind == "opening":
        points += [(f"control.points[{i}]", p, True) for i, p in enumerate(scene.control.points)]
    for key, point, unique in points:
        at = np.linalg.norm(nodes[:, :len(point)] - np.array(point), axis=1) < tol
        count = int(np.count_nonzero(at))
        if count == 0 or (unique and count > 1):
            raise SceneError(key, f"no mesh vertex at {list(point)}" if count == 0 else
                             f"{count} mesh vertices at {list(point)} (bodies meet there); "
                             "pick a vertex of one body")


def build_mesh(g: Geometry, comm: MPI.Comm, gdim: int = 2) -> MeshData:
    """Build (or read) the mesh of a scene and distribute it over ``comm``.

    Raises:
        SceneError: The mesh file cannot be read or has no physical groups.
    """
    import gmsh

    names = error = cached = None
    if comm.rank == 0:
        names, error, cached = _generate(gmsh, g)
    names, error, cached = comm.bcast((names, error, cached), root=0)
    if error is not None:
        if comm.rank == 0:
            gmsh.finalize()
        raise SceneError(*error)
    try:
        mesh, cell_tags, facet_tags = compat.model_to_mesh(gmsh.model, comm, 0, gdim)
    finally:
        if comm.rank == 0:
            gmsh.finalize()
    mesh.topology.create_connectivity(mesh.topology.dim - 1, mesh.topology.dim)
    return MeshData(mesh, cell_tags, facet_tags, names[0], names[1], cached)
