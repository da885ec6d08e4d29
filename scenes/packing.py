"""Heightmap packer: drops rectangular footprints onto a support so packages touch and stack.

The support's top surface is rasterized into square cells (default 5 mm). Each cell keeps the
height of the highest thing on it and whether a package may rest on it (box tops: yes; soft bags,
whose tops are curved: no). A new package at yaw `theta`:

1. tries random positions; a position is valid at level `L` = max height under its footprint if
   the footprint stays inside the region and either L == 0 (on the support) or the package stacks:
   at least `min_support` of its footprint cells are within 5 mm of L, all those are stackable,
   the cell under its centre is supported (so it cannot tip) and its top stays below `max_top`;
2. a ground-level package then slides one cell at a time toward the centroid of what is already
   there until the next step would collide (or leave the region), so neighbours end up touching
   (gap below one cell).

Footprints are marked dilated by half a cell and tested undilated, so two footprints never overlap
by more than a fraction of a cell and touching neighbours leave a gap below one cell (5 mm).
All randomness comes from the rng passed in; positions are cell-quantized.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Placement:
    x: float  # footprint centre in support coordinates (m)
    y: float
    level: float  # height of the package bottom above the support top (m)
    theta: float  # yaw (rad)


class HeightmapPacker:
    def __init__(self, size_x: float, size_y: float, cell: float = 0.005, min_support: float = 0.65):
        self.cell = float(cell)
        self.nx = max(1, int(np.floor(size_x / cell)))
        self.ny = max(1, int(np.floor(size_y / cell)))
        # region [-nx*c/2, nx*c/2] x [-ny*c/2, ny*c/2], cell (i, j) centre at ((i+0.5)c - X/2, ...)
        self.half_x = self.nx * cell / 2.0
        self.half_y = self.ny * cell / 2.0
        self.height = np.zeros((self.nx, self.ny))
        self.stackable = np.ones((self.nx, self.ny), bool)
        self.min_support = float(min_support)
        self._centres: list[tuple[float, float]] = []

    def _mask(self, sx: float, sy: float, theta: float, dilate: float) -> np.ndarray:
        """Boolean footprint mask on a (2ri+1) x (2rj+1) cell window centred on the footprint's centre
        cell, cropped to the footprint (the mask is point-symmetric, so the crop stays centred)."""
        c, s = np.cos(theta), np.sin(theta)
        ex, ey = sx / 2 + dilate, sy / 2 + dilate
        # half extents of the rotated rectangle's bounding box, in cells (+1 for safety)
        ri = int(np.ceil((abs(c) * ex + abs(s) * ey) / self.cell)) + 1
        rj = int(np.ceil((abs(s) * ex + abs(c) * ey) / self.cell)) + 1
        gx = (np.arange(-ri, ri + 1) * self.cell)[:, None]
        gy = (np.arange(-rj, rj + 1) * self.cell)[None, :]
        m = (np.abs(c * gx + s * gy) <= ex) & (np.abs(-s * gx + c * gy) <= ey)
        rows, cols = np.nonzero(m.any(axis=1))[0], np.nonzero(m.any(axis=0))[0]
        if not len(rows):
            m[ri, rj] = True
            rows, cols = np.array([ri]), np.array([rj])
        ci = max(ri - rows[0], rows[-1] - ri)
        cj = max(rj - cols[0], cols[-1] - rj)
        return m[ri - ci: ri + ci + 1, rj - cj: rj + cj + 1]

    def _window(self, i: int, j: int, m: np.ndarray):
        """Grid slices under a mask centred on cell (i, j); None if the mask leaves the region."""
        ri, rj = m.shape[0] // 2, m.shape[1] // 2
        if i - ri < 0 or j - rj < 0 or i + ri >= self.nx or j + rj >= self.ny:
            return None
        return slice(i - ri, i + ri + 1), slice(j - rj, j + rj + 1)

    def _cell_xy(self, i: int, j: int) -> tuple[float, float]:
        return (i + 0.5) * self.cell - self.half_x, (j + 0.5) * self.cell - self.half_y

    def place(self, sx: float, sy: float, theta: float, rng: np.random.Generator, allow_stack: bool,
              height: float = 0.0, max_top: float = np.inf, tries: int = 40) -> Placement | None:
        """Find a position for a footprint sx x sy (m) at yaw theta for a package `height` tall whose
        top must stay below `max_top`; None if none found."""
        if height > max_top:
            return None
        m = self._mask(sx, sy, theta, 0.0)
        # candidate centres only where the footprint fits in the region
        hx, hy = m.shape[0] // 2, m.shape[1] // 2
        if 2 * hx + 1 > self.nx or 2 * hy + 1 > self.ny:
            return None
        # all candidates drawn at once, then taken in order: the first valid one wins
        ci = rng.integers(hx, self.nx - hx, size=tries)
        cj = rng.integers(hy, self.ny - hy, size=tries)
        view = np.lib.stride_tricks.sliding_window_view(self.height, m.shape)
        chunk = 8  # candidates evaluated together (a window copy each; big footprints are big copies)
        for k in range(tries):
            if k % chunk == 0:
                windows = view[ci[k:k + chunk] - hx, cj[k:k + chunk] - hy]
                levels = (windows * m).max(axis=(1, 2))  # heights are >= 0, so masking by product is exact
            i, j, level = int(ci[k]), int(cj[k]), float(levels[k % chunk])
            if level > 0.0:
                if not allow_stack or level + height > max_top:
                    continue
                si, sj = self._window(i, j, m)
                hs = windows[k % chunk][m]
                top = hs >= level - 0.005
                if top.mean() < self.min_support or not self.stackable[si, sj][m][top].all():
                    continue
                # the centre cell must be supported, so the package does not tip over an edge
                if self.height[i, j] < level - 0.005:
                    continue
                x, y = self._cell_xy(i, j)
                return Placement(x, y, level, theta)
            i, j = self._slide(i, j, m)
            x, y = self._cell_xy(i, j)
            return Placement(x, y, 0.0, theta)
        return None

    def _free(self, i: int, j: int, m: np.ndarray) -> bool:
        w = self._window(i, j, m)
        if w is None:
            return False
        return not (self.height[w] * m).any()

    def _slide(self, i: int, j: int, m: np.ndarray) -> tuple[int, int]:
        if not self._centres:
            return i, j
        x, y = self._cell_xy(i, j)
        tx, ty = np.mean(np.asarray(self._centres), axis=0)
        dx, dy = tx - x, ty - y
        n = np.hypot(dx, dy)
        if n < self.cell:
            return i, j
        dx, dy = dx / n, dy / n
        steps = int(n / self.cell)
        fi, fj = float(i), float(j)
        for _ in range(steps):
            ni, nj = int(round(fi + dx)), int(round(fj + dy))
            if not self._free(ni, nj, m):
                break
            fi, fj = fi + dx, fj + dy
            i, j = ni, nj
        return i, j

    def mark(self, p: Placement, sx: float, sy: float, height: float, stackable: bool) -> None:
        m = self._mask(sx, sy, p.theta, 0.5 * self.cell)
        i = int(round((p.x + self.half_x) / self.cell - 0.5))
        j = int(round((p.y + self.half_y) / self.cell - 0.5))
        ri, rj = m.shape[0] // 2, m.shape[1] // 2
        i0, j0 = i - ri, j - rj
        ci0, ci1 = max(i0, 0), min(i + ri + 1, self.nx)
        cj0, cj1 = max(j0, 0), min(j + rj + 1, self.ny)
        sub = m[ci0 - i0: ci1 - i0, cj0 - j0: cj1 - j0]
        hv = self.height[ci0:ci1, cj0:cj1]
        hv[sub] = np.maximum(hv[sub], p.level + height)
        sv = self.stackable[ci0:ci1, cj0:cj1]
        sv[sub] = stackable
        if p.level == 0.0:
            self._centres.append((p.x, p.y))
