"""The ``fields.xdmf`` time series: XDMF 3 that ParaView and meshio read whole.

Why not ``dolfinx.io.XDMFFile``: DOLFINx 0.5.2 writes one temporal collection per function
and rewrites the whole XML at every call; ParaView's default reader then shows the fields as
separate blocks (D as a grey shape), meshio's ``TimeSeriesReader`` finds only the last
collection, and a kill during a rewrite can leave no readable XML at all.

Layout written here (see docs/scenes.md, "What a run writes")::

    fields.xdmf              one <Grid CollectionType="Temporal">, in it one uniform <Grid>
                             per written step, <Time Value="n"> (the step number, 0 the
                             initial state), every field an <Attribute>, the step's load
                             factor (and control) as <Information>.
    fields/mesh.h5           /geometry (nodes, gdim) float64, /topology (cells, nodes per
                             cell) int64: written once, before the first step
    fields/step_<n>.h5       /<field> float64: (nodes, 3) vectors, (nodes,) or (cells,)
                             scalars; the step's numbers as attributes of the root group

Nodes are in the order of the input mesh's nodes and cells in the order of its cells (both
as gmsh gave them to DOLFINx), so a serial and a parallel run write the same files.

Kill-safety and cost: a step's ``.h5`` is written under a temporary name, closed and renamed
before the XML names it, and never opened for writing again, so the XML only ever names
complete files that nothing rewrites. (One ``.h5`` for the whole series is not kill-safe:
HDF5 rewrites the file's group metadata at every append, and a SIGKILL during one append
left an earlier step's group unreachable in one of six Debian 13 runs.) The XML is created
whole (``fields.xdmf.tmp`` then ``os.replace``) and then grows in place: each step is one
``pwrite`` of the step's grid followed by the closing tags, over the old closing tags. A
catchable signal (SIGINT, SIGTERM) never lands inside that system call, so the file is
always whole; SIGKILL can cut it only if it arrives during those few microseconds and the
write spans a page boundary (:func:`repair` then cuts it back to its last whole step). A
step therefore costs the same at step 1000 as at step 10 (``benchmarks/output_cost.py``).
No file is open between steps: ParaView can open the results during the run.
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from contactdamage import compat

# XDMF topology type and the permutation from DOLFINx's node order of a cell to XDMF's
# (DOLFINx numbers quadrilaterals and hexahedra in tensor-product order, XDMF around).
_CELL_TYPES = {
    "triangle": ("Triangle", None),
    "quadrilateral": ("Quadrilateral", [0, 1, 3, 2]),
    "tetrahedron": ("Tetrahedron", None),
    "hexahedron": ("Hexahedron", [0, 1, 3, 2, 4, 5, 7, 6]),
}


class GlobalOrder:
    """Where this rank's owned nodes and cells go in the written (input-ordered) mesh.

    Collective: every rank builds it and calls its gathers; rank 0 gets the data.

    Args:
        mesh: The DOLFINx mesh (degree-1 geometry).

    Attributes:
        points: Rank 0: node coordinates (nodes, gdim) in file order; others None.
        cells: Rank 0: node indices of each cell (cells, nodes per cell), XDMF order.
        cell_type: The XDMF topology type.
    """

    def __init__(self, mesh):
        self.mesh = mesh
        self.comm = mesh.comm
        tdim, gdim = mesh.topology.dim, mesh.geometry.dim
        self.num_nodes = mesh.geometry.index_map().size_local
        self.num_cells = mesh.topology.index_map(tdim).size_local
        self.cell_type, permutation = _CELL_TYPES[mesh.topology.cell_name()]
        node_input = compat.input_node_indices(mesh)
        self._geometry_dofmap = compat.geometry_dofmap(mesh)
        connectivity = node_input[self._geometry_dofmap[:self.num_cells]]
        if permutation is not None:
            connectivity = connectivity[:, permutation]
        local = (node_input[:self.num_nodes], mesh.geometry.x[:self.num_nodes, :gdim],
                 compat.original_cell_indices(mesh)[:self.num_cells], connectivity)
        gathered = self.comm.gather(local, root=0)
        self.points = self.cells = None
        self._node_dest = self._cell_dest = None
        if self.comm.rank == 0:
            nodes, x, cells, connectivity = (np.concatenate(part)
                                            for part in zip(*gathered, strict=True))
            # Rank of each input index among all of them: contiguous file indices even if
            # the input numbered nodes with gaps (nodes of no cell are dropped on input).
            node_order = np.argsort(nodes, kind="stable")
            sorted_nodes = nodes[node_order]
            if np.any(np.diff(sorted_nodes) == 0):
                raise RuntimeError("a geometry node is owned by two ranks")
            self._node_dest = np.empty(len(nodes), dtype=np.int64)
            self._node_dest[node_order] = np.arange(len(nodes))
            self.points = np.empty_like(x)
            self.points[self._node_dest] = x
            cell_order = np.argsort(cells, kind="stable")
            self._cell_dest = np.empty(len(cells), dtype=np.int64)
            self._cell_dest[cell_order] = np.arange(len(cells))
            self.cells = np.empty_like(connectivity)
            self.cells[self._cell_dest] = np.searchsorted(sorted_nodes, connectivity)
        self._node_dofs = {}

    def _gather(self, owned: np.ndarray, dest: np.ndarray | None) -> np.ndarray | None:
        parts = self.comm.gather(np.ascontiguousarray(owned, dtype=np.float64), root=0)
        if self.comm.rank != 0:
            return None
        values = np.concatenate(parts)
        out = np.empty_like(values)
        out[dest] = values
        return out

    def gather_nodes(self, owned: np.ndarray) -> np.ndarray | None:
        """Values at the owned nodes, (num_nodes, ...) -> the whole mesh's on rank 0."""
        return self._gather(owned, self._node_dest)

    def gather_cells(self, owned: np.ndarray) -> np.ndarray | None:
        """Values of the owned cells, (num_cells, ...) -> the whole mesh's on rank 0."""
        return self._gather(owned, self._cell_dest)

    def at_nodes(self, function) -> np.ndarray:
        """A degree-1 Lagrange function's values at the owned nodes, (num_nodes, block size).

        Collective (it updates the ghosts first: an owned node can carry a ghost dof).

        Raises:
            ValueError: The function is not degree-1 Lagrange on this mesh's nodes.
        """
        space = function.function_space
        key = id(space)
        if key not in self._node_dofs:
            dofs = compat.dofmap_array(space)
            if dofs.shape != self._geometry_dofmap.shape:
                raise ValueError(f"{function.name}: not a degree-1 field on the mesh nodes")
            # A P1 element and the P1 coordinate element number a cell's nodes alike.
            node_dofs = np.empty(len(self.mesh.geometry.x), dtype=np.int64)
            node_dofs[self._geometry_dofmap.ravel()] = dofs.ravel()
            # Keep the space alive so that its id is not reused by another space.
            self._node_dofs[key] = (space, node_dofs[:self.num_nodes])
        node_dofs = self._node_dofs[key][1]
        compat.scatter_forward(function)
        block = space.dofmap.index_map_bs
        return function.x.array.reshape(-1, block)[node_dofs]


# Room kept free on the results' disk beyond a step's own data: history.csv, summary.json
# and the plots of the end of the run must still fit after the last step (bytes).
RESERVE_BYTES = 2 ** 18


MESH_FILE = "mesh.h5"


def step_file(step: int) -> str:
    """The name of step ``step``'s ``.h5`` in the ``fields`` folder."""
    return f"step_{step:06d}.h5"


class TimeSeriesFile:
    """The XDMF 3 file and the HDF5 files of one time series; used on rank 0 only.

    Args:
        path: The ``.xdmf`` file; the heavy data goes to the folder of the same stem beside it
            (``fields/`` for ``fields.xdmf``).
        points: Node coordinates (nodes, gdim).
        cells: Node indices of each cell (cells, nodes per cell), XDMF node order.
        cell_type: XDMF topology type (``Triangle``, ``Quadrilateral``, ...).
        keep: Continue an existing series (a run continued from a checkpoint), keeping the
            steps for which it is true; None: start a new one.
    """

    def __init__(self, path: str | Path, points: np.ndarray, cells: np.ndarray,
                 cell_type: str, keep: Callable[[int], bool] | None = None):
        self.path = Path(path)
        self.folder = self.path.with_suffix("")
        self.num_nodes, self.num_cells = len(points), len(cells)
        if keep is None:
            self.folder.mkdir(exist_ok=True)
            _write_h5(self.folder / MESH_FILE,
                      {"geometry": np.asarray(points, dtype=np.float64),
                       "topology": np.asarray(cells, dtype=np.int64)}, {})
        mesh = f"{self.folder.name}/{MESH_FILE}"  # paths in the XML are relative to it
        geometry = "XY" if points.shape[1] == 2 else "XYZ"
        # Every step's grid names the same two datasets: the mesh is stored once.
        self._mesh_xml = (
            f'      <Topology TopologyType="{cell_type}" NumberOfElements="{len(cells)}" '
            f'NodesPerElement="{cells.shape[1]}">\n'
            f'        <DataItem Dimensions="{len(cells)} {cells.shape[1]}" NumberType="Int" '
            f'Precision="8" Format="HDF">{mesh}:/topology</DataItem>\n'
            f'      </Topology>\n'
            f'      <Geometry GeometryType="{geometry}">\n'
            f'        <DataItem Dimensions="{len(points)} {points.shape[1]}" NumberType="Float" '
            f'Precision="8" Format="HDF">{mesh}:/geometry</DataItem>\n'
            f'      </Geometry>\n')
        self.steps: list[int] = []
        if keep is not None:
            self._resume(points, keep)
            return
        # Create the XML whole, then keep where its closing tags start: each step goes there.
        replace_whole(self.path, _HEAD + _TAIL)
        self._tail_offset = len(_HEAD)

    def _resume(self, points: np.ndarray, keep: Callable[[int], bool]) -> None:
        """Take up an existing series: the steps that ``keep`` refuses are taken out, first
        from the XML, then their files (and any file no kept step names) from the folder.

        Raises:
            ValueError: The files are not a series of this mesh, or a kept step's file is
                missing.
        """
        import h5py

        repair(self.path)
        data = self.path.read_bytes()
        body = data[len(_HEAD):len(data) - len(_TAIL)]
        grids = [g + _GRID_END for g in body.split(_GRID_END)[:-1]]
        mesh = self.folder / MESH_FILE
        if not mesh.exists():
            raise ValueError(f"{mesh} is missing")
        with h5py.File(mesh, "r") as f:
            if f["geometry"].shape != np.shape(points):
                raise ValueError(f"{mesh}: not the mesh of this scene")
        kept = []
        for grid in grids:
            step = int(grid.split(b'<Time Value="', 1)[1].split(b'"', 1)[0])
            if keep(step):
                if not (self.folder / step_file(step)).exists():
                    raise ValueError(f"{self.folder / step_file(step)} is missing")
                kept.append((step, grid))
        self.steps = [step for step, _ in kept]
        xml = _HEAD + b"".join(grid for _, grid in kept)
        replace_whole(self.path, xml + _TAIL)
        self._tail_offset = len(xml)
        names = {step_file(step) for step in self.steps} | {MESH_FILE}
        for file in self.folder.iterdir():
            if file.name not in names:
                file.unlink()

    def write_step(self, step: int, fields: list[tuple[str, str, np.ndarray]],
                   information: dict[str, float]) -> None:
        """Add one step: its ``.h5`` to the folder, then its grid to the XML.

        Args:
            step: The step number (the XDMF time; 0 the initial state), increasing.
            fields: ``(name, center, values)`` in the order to list them; center
                ``"Node"`` (values (nodes,) or (nodes, 3)) or ``"Cell"`` (values (cells,)).
            information: Extra numbers of the step (load factor, control), as
                ``<Information>`` and HDF5 attributes of the step file's root group.

        Raises:
            ValueError: ``step`` does not increase, or a field's shape does not fit its
                center.
            OSError: The disk cannot take the step (nothing of it is written then).
        """
        if self.steps and step <= self.steps[-1]:
            raise ValueError(f"step {step} written after step {self.steps[-1]}")
        checked = {}
        for name, center, values in fields:  # all checked before a file is touched
            values = np.asarray(values, dtype=np.float64)
            fits = {"Node": [(self.num_nodes,), (self.num_nodes, 3)],
                    "Cell": [(self.num_cells,)]}.get(center, [])
            if values.shape not in fits:
                raise ValueError(f"{name}: shape {values.shape} does not fit {center} data "
                                 f"({self.num_nodes} nodes, {self.num_cells} cells)")
            checked[name] = (center, values)
        # A disk that cannot take the step is found before a file is touched: HDF5 reports
        # a full disk only as ignored errors, and the step's datasets would be broken.
        need = sum(v.nbytes for _, v in checked.values()) + 4096 * (len(checked) + 2) \
            + RESERVE_BYTES
        free = shutil.disk_usage(self.path.parent).free
        if free < need:
            raise OSError(errno.ENOSPC, f"no space left on the device for step {step} "
                                        f"({need} bytes needed, {free} free)", str(self.path))
        file = step_file(step)
        _write_h5(self.folder / file, {key: values for key, (_, values) in checked.items()},
                  {"step": step, **information})
        attributes = []
        for key, (center, values) in checked.items():
            kind = "Scalar" if values.ndim == 1 else "Vector"
            dims = " ".join(str(n) for n in values.shape)
            attributes.append(
                f'      <Attribute Name={quoteattr(key)} AttributeType="{kind}" '
                f'Center="{center}">\n'
                f'        <DataItem Dimensions="{dims}" NumberType="Float" Precision="8" '
                f'Format="HDF">{self.folder.name}/{file}:/{key}</DataItem>\n'
                f'      </Attribute>\n')
        info = "".join(f'      <Information Name={quoteattr(k)} Value="{float(v)!r}"/>\n'
                       for k, v in information.items())
        grid = (f'    <Grid Name="step_{step}" GridType="Uniform">\n'
                f'      <Time Value="{step}"/>\n{info}{self._mesh_xml}'
                f'{"".join(attributes)}    </Grid>\n').encode()
        # One system call writes the grid and the closing tags over the old closing tags.
        fd = os.open(self.path, os.O_WRONLY)
        try:
            written = os.pwrite(fd, grid + _TAIL, self._tail_offset)
        finally:
            os.close(fd)
        if written != len(grid) + len(_TAIL):
            raise OSError(errno.EIO, f"short write of step {step} to the XML", str(self.path))
        self._tail_offset += len(grid)
        self.steps.append(step)


def _write_h5(path: Path, datasets: dict[str, np.ndarray], attributes: dict[str, float]) -> None:
    """Write an HDF5 file whole (:func:`_renamed_into_place`)."""
    import h5py

    with _renamed_into_place(path) as tmp, h5py.File(tmp, "w") as f:
        for key, value in attributes.items():
            f.attrs[key] = value
        for key, values in datasets.items():
            f.create_dataset(key, data=values)


_HEAD = (b'<?xml version="1.0"?>\n<Xdmf Version="3.0">\n  <Domain>\n'
         b'  <Grid Name="TimeSeries" GridType="Collection" CollectionType="Temporal">\n')
_TAIL = b"  </Grid>\n  </Domain>\n</Xdmf>\n"
_GRID_END = b"    </Grid>\n"


def repair(path: str | Path) -> int:
    """Cut an XML that a SIGKILL left in the middle of a step back to its whole steps.

    Args:
        path: The ``fields.xdmf`` file.

    Returns:
        The number of bytes cut (0 if the file was whole).

    Raises:
        ValueError: The file is not one that :class:`TimeSeriesFile` wrote.
    """
    path = Path(path)
    data = path.read_bytes()
    if data.endswith(_TAIL):
        return 0
    if not data.startswith(_HEAD):
        raise ValueError(f"{path}: not a fields.xdmf written by contactdamage")
    end = data.rfind(_GRID_END)
    keep = end + len(_GRID_END) if end >= len(_HEAD) else len(_HEAD)
    replace_whole(path, data[:keep] + _TAIL)
    return len(data) - keep


@contextmanager
def _renamed_into_place(path: Path) -> Iterator[Path]:
    """Yields ``<name>.tmp`` for the block to write (and close), then renames it to
    ``path``: a reader, or a kill, finds the whole file or none."""
    tmp = path.with_name(path.name + ".tmp")
    yield tmp
    os.replace(tmp, path)


def replace_whole(path: Path, data: bytes) -> None:
    """Write ``path`` atomically (``<name>.tmp`` then a rename): a reader sees all or none."""
    with _renamed_into_place(path) as tmp:
        tmp.write_bytes(data)
