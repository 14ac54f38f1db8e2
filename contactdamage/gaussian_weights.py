"""Normalised, truncated Gaussian weights between two point sets, evaluated tile by tile.

The integral nonlocal model (:class:`contactdamage.nonlocal_.IntegralAverager`) averages
``y_i = sum_j w_ij V_j v_j / sum_j w_ij V_j`` with ``w_ij = exp(-r_ij**2 / (2 s**2))`` for
the column points ``j`` of the same body as row point ``i`` and ``r_ij <= cutoff * s``.
:class:`GaussianWeights` holds what this needs in memory linear in the point count: the
points, sorted into a grid of square bins, and one row sum per row point. It can

* store the weights as a CSR matrix (:meth:`GaussianWeights.store`): 12 bytes a weight,
  filled block by block, so the peak of the build is the matrix plus one block;
* apply them without storing them (:meth:`GaussianWeights.apply`): each call recomputes
  the weights tile by tile, 3 to 7 times the cost of the stored product, for meshes
  whose weights do not fit in memory (at a fixed ``s`` their number grows as the square
  of the point count).

A tile is the row points of one bin against the column points of the bins within
``cutoff * s`` of it. Sorting the columns by (body, bin) makes each row of neighbouring
bins one contiguous run, so a tile is a few slices and a dense distance block, with no
per-pair Python. Free of dolfinx: points in, numbers out.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import scipy.sparse

#: GB per rank that the integral model's stored weights may take by default; beyond, they
#: are evaluated in every average.
DEFAULT_MEMORY_LIMIT = 2.0

# Target entries of one dense distance block (rows x columns): a few MB, cache-sized.
_BLOCK_ENTRIES = 1 << 19
# Mean column points wanted in a bin; coarser bins where points are sparse (fewer tiles).
_POINTS_PER_BIN = 32
# At most this many bins span the cut-off radius: finer bins cut fewer far pairs.
_MAX_SPLIT = 3


class GaussianWeights:
    """Row-normalised, truncated Gaussian weights of ``rows`` against ``columns``.

    Attributes:
        length: The Gaussian's standard deviation ``s``.
        radius: The cut-off radius ``cutoff * s``.
        row_sums: ``sum_j w_ij V_j`` of every row point (positive where a row point has a
            column point of its body within the radius).
        counts: Number of weights of every row point.
        num_weights: ``counts.sum()``.
        split: Bins per cut-off radius (1 to 3; finer where a bin still holds points).
    """

    def __init__(
        self,
        rows: np.ndarray,
        row_bodies: np.ndarray,
        columns: np.ndarray,
        column_bodies: np.ndarray,
        column_volumes: np.ndarray,
        length: float,
        cutoff: float,
    ) -> None:
        """Sort the points into bins and compute the row sums (one pass over the tiles).

        Args:
            rows: Row point coordinates, shape (m, gdim).
            row_bodies: Body id of every row point, shape (m,).
            columns: Column point coordinates, shape (n, gdim).
            column_bodies: Body id of every column point, shape (n,).
            column_volumes: Integration volume of every column point, shape (n,).
            length: Standard deviation ``s`` > 0.
            cutoff: Truncation radius in units of ``s``, > 0.
        """
        self.rows = np.ascontiguousarray(rows, dtype=np.float64)
        self.columns = np.ascontiguousarray(columns, dtype=np.float64)
        self.volumes = np.asarray(column_volumes, dtype=np.float64)
        self.length = float(length)
        self.radius = float(cutoff) * self.length
        self._exponent = -0.5 / self.length**2
        self.split, self._order, self._tiles = self._make_tiles(np.asarray(row_bodies),
                                                                np.asarray(column_bodies))
        m = self.rows.shape[0]
        self.counts = np.zeros(m, dtype=np.int64)
        self.row_sums = np.zeros(m)
        for r, cols, w, inside in self._blocks():
            self.counts[r] = inside.sum(axis=1)
            self.row_sums[r] = w @ self.volumes[cols]
        self.num_weights = int(self.counts.sum())
        # 1 / row sum, 0 for a row point without weights.
        self._scale = np.zeros(m)
        np.divide(1.0, self.row_sums, out=self._scale, where=self.row_sums > 0)
        # The order in which the blocks visit the rows (rows without weights last): the
        # stored matrix's row order, so that each block fills one contiguous run of it.
        visited = np.concatenate([rows for rows, runs in self._tiles if runs]
                                 or [np.zeros(0, dtype=np.int64)])
        self._row_order = np.concatenate((visited, np.setdiff1d(np.arange(m), visited)))
        self._stored = None

    def _make_tiles(self, row_bodies: np.ndarray, column_bodies: np.ndarray) -> tuple:
        """The bins per radius, the columns' order by (body, bin), and the tiles: (row ids,
        column runs in that order) of every occupied row bin."""
        columns, radius = self.columns, self.radius
        n, gdim = columns.shape
        if n == 0 or self.rows.shape[0] == 0:
            return 1, np.zeros(0, dtype=np.int64), []
        lower = columns.min(axis=0)
        extent = columns.max(axis=0) - lower
        # Bins of radius / split, split from the mean spacing so that a bin holds some points.
        spread = extent[extent > 0]
        split = 1
        if spread.size:
            wanted = (np.prod(spread) / n * _POINTS_PER_BIN) ** (1.0 / spread.size)
            split = int(np.clip(np.floor(radius / wanted), 1, _MAX_SPLIT))
        size = radius / split
        shape = np.floor(extent / size).astype(np.int64) + 1
        bodies, column_body_ids = np.unique(column_bodies, return_inverse=True)
        full_shape = (bodies.size, *shape)

        def keys(points: np.ndarray, body_ids: np.ndarray) -> np.ndarray:
            cells = np.clip(np.floor((points - lower) / size).astype(np.int64), 0, shape - 1)
            return np.ravel_multi_index((body_ids, *cells.T), full_shape)

        column_keys = keys(columns, column_body_ids)
        order = np.argsort(column_keys, kind="stable")
        sorted_keys = column_keys[order]

        # Row points of a body that no column point has get no weights (and no tile).
        position = np.minimum(np.searchsorted(bodies, row_bodies), bodies.size - 1)
        row_ids = np.flatnonzero(bodies[position] == row_bodies)
        row_keys = keys(self.rows[row_ids], position[row_ids])
        by_key = np.argsort(row_keys, kind="stable")
        unique_keys, first = np.unique(row_keys[by_key], return_index=True)
        groups = np.split(row_ids[by_key], first[1:])
        # Neighbour bins: every offset along the leading axes, one run along the last one.
        offsets = np.array(list(np.ndindex(*[2 * split + 1] * (gdim - 1))), dtype=np.int64)
        offsets = offsets.reshape(-1, gdim - 1) - split
        tiles = []
        for key, group in zip(unique_keys, groups, strict=True):
            body, *cell = np.unravel_index(key, full_shape)
            lead = np.asarray(cell[:-1], dtype=np.int64) + offsets
            lead = lead[np.all((lead >= 0) & (lead < shape[:-1]), axis=1)]
            low = np.full(len(lead), max(cell[-1] - split, 0))
            high = np.full(len(lead), min(cell[-1] + split, shape[-1] - 1))
            body_ids = np.full(len(lead), body)
            k0 = np.ravel_multi_index((body_ids, *lead.T, low), full_shape)
            k1 = np.ravel_multi_index((body_ids, *lead.T, high), full_shape)
            a = np.searchsorted(sorted_keys, k0, side="left")
            b = np.searchsorted(sorted_keys, k1, side="right")
            tiles.append((group, [(i, j) for i, j in zip(a, b, strict=True) if j > i]))
        return split, order, tiles

    def _blocks(self) -> Iterator:
        """(row ids, column ids, weights w_ij, inside mask) block by block, rows in
        ``_row_order``."""
        radius2 = self.radius**2
        for rows, runs in self._tiles:
            if not runs:
                continue
            cols = np.concatenate([self._order[a:b] for a, b in runs])
            xc = self.columns[cols]
            chunk = max(1, _BLOCK_ENTRIES // cols.size)
            for k in range(0, rows.size, chunk):
                r = rows[k:k + chunk]
                xr = self.rows[r]
                d2 = (xr[:, 0, None] - xc[None, :, 0]) ** 2
                for axis in range(1, xr.shape[1]):
                    d2 += (xr[:, axis, None] - xc[None, :, axis]) ** 2
                inside = d2 <= radius2
                w = np.exp(self._exponent * d2)
                w *= inside
                yield r, cols, w, inside

    def _index_type(self) -> type:
        fits = max(self.num_weights, self.columns.shape[0]) < 2**31
        return np.int32 if fits else np.int64

    def matrix_bytes(self) -> int:
        """Bytes that :meth:`store` takes: a CSR matrix of 8-byte values."""
        index = np.dtype(self._index_type()).itemsize
        return self.num_weights * (8 + index) + (self.rows.shape[0] + 1) * index

    @property
    def stored(self) -> bool:
        """:meth:`store` was called: :meth:`apply` is a sparse product."""
        return self._stored is not None

    def store(self) -> None:
        """Compute the normalised weights once and keep them (:meth:`matrix_bytes`)."""
        m, n = self.rows.shape[0], self.columns.shape[0]
        index = self._index_type()
        indptr = np.zeros(m + 1, dtype=index)
        np.cumsum(self.counts[self._row_order], out=indptr[1:])
        indices = np.empty(self.num_weights, dtype=index)
        data = np.empty(self.num_weights)
        scale = self._scale
        start = 0
        for r, cols, w, inside in self._blocks():
            w *= self.volumes[cols][None, :]
            w *= scale[r][:, None]
            end = start + int(self.counts[r].sum())
            # Row-major: the rows' runs one after the other. (np.compress: several times
            # faster than boolean indexing.)
            flat = inside.ravel()
            np.compress(flat, w.ravel(), out=data[start:end])
            np.compress(flat, np.broadcast_to(cols.astype(index), w.shape).ravel(),
                        out=indices[start:end])
            start = end
        # Within a row, columns come tile run by run, so not in increasing order.
        self._stored = scipy.sparse.csr_matrix((data, indices, indptr), shape=(m, n))

    def matrix(self) -> scipy.sparse.csr_matrix:
        """The normalised weights ``w_ij V_j / sum_j w_ij V_j`` as a CSR matrix (m, n), rows
        in the row points' order (a copy; :meth:`store` is called if it was not)."""
        if self._stored is None:
            self.store()
        inverse = np.empty_like(self._row_order)
        inverse[self._row_order] = np.arange(self._row_order.size)
        return self._stored[inverse]

    def apply(self, values: np.ndarray) -> np.ndarray:
        """The normalised average of column ``values`` at every row point.

        Args:
            values: One value per column point, shape (n,).

        Returns:
            Shape (m,); 0 at row points without weights.
        """
        values = np.asarray(values, dtype=np.float64)
        out = np.zeros(self.rows.shape[0])
        if self._stored is not None:
            out[self._row_order] = self._stored @ values
            return out
        weighted = self.volumes * values
        for r, cols, w, _ in self._blocks():
            out[r] = w @ weighted[cols]
        return out * self._scale
