"""Parcel geometry: cardboard boxes with labels and tape, and deformed poly bags as meshes.

Size classes follow the paper's grasping table (Supp. "Real-World Industrial Deployment") as
defined in docs/materials.md: by the smallest edge, small < 10 cm, medium 10-30 cm, large > 30 cm.

Poly bag model: a closed "pillow" mesh on a fixed (nu x nv) grid over the bag's footprint
[-a, a] x [-b, b] (object frame, bottom at z = 0). The top sheet's height is

    z(u, v) = h * E(u, v) * (1 + sum_k A_k exp(-|(u, v) - c_k|^2 / (2 s_k^2)))
    E(u, v) = ((1 - |u|^p) (1 - |v|^p))^q,   u = x / a, v = y / b in [-1, 1]

i.e. a puffed plateau falling to a flat seam (z = 0) at the border, with smooth random bulges and
dents (A_k in +-`bump`). The bottom sheet is flat (z = 0) and shares the border vertices, so the
mesh is watertight. Every bag has the same topology (same vertex/face counts), so a renderer can
keep a fixed pool of bag meshes and only rewrite vertex positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SIZE_CLASSES = ("small", "medium", "large")
# smallest-edge bounds (m) per class and the largest allowed edge (m)
SMALLEST_EDGE = {"small": (0.03, 0.095), "medium": (0.10, 0.29), "large": (0.31, 0.45)}
LARGEST_EDGE = {"small": 0.3, "medium": 0.45, "large": 0.6}

BAG_NU, BAG_NV = 13, 9  # top grid resolution -> 2*(12*8)*2 = 384 triangles per bag


def size_class_of(dims) -> str:
    m = float(min(dims))
    return "small" if m < 0.10 else ("medium" if m <= 0.30 else "large")


def box_dims(size_class: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """(length x, width y, height z) of a box in `size_class`; it usually rests on its largest face."""
    lo, hi = SMALLEST_EDGE[size_class]
    m = rng.uniform(lo, hi)
    # skewed toward the short end: most parcels are compact, few are long
    others = m + (max(m, LARGEST_EDGE[size_class]) - m) * rng.random(2) ** 1.7
    if rng.random() < 0.75:  # resting on its largest face: the smallest edge is the height
        return float(max(others)), float(min(others)), float(m)
    dims = [m, float(others[0]), float(others[1])]
    k = int(rng.integers(3))
    h = dims.pop(k)
    return float(max(dims)), float(min(dims)), float(h)


def bag_dims(size_class: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """(length, width, peak thickness) of a poly bag. Bags are flat: thickness is the smallest edge,
    capped at 18 cm (a well-stuffed mailer); generators only make small and medium bags."""
    lo, hi = SMALLEST_EDGE[size_class]
    t = rng.uniform(max(lo, 0.02), max(min(hi, 0.18), max(lo, 0.02)))
    big = LARGEST_EDGE[size_class]
    ab = rng.uniform(max(t * 1.5, 0.15), big, size=2)
    return float(max(ab)), float(min(ab)), float(t)


@dataclass
class BagShape:
    a: float  # half length (m)
    b: float  # half width (m)
    h: float  # peak height (m)
    p: float
    q: float
    bumps: np.ndarray  # (K, 4): cu, cv, sigma, amplitude

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Top-sheet height (m) over object coordinates x, y (0 outside the footprint)."""
        u = np.clip(np.abs(np.asarray(x) / self.a), 0.0, 1.0)
        v = np.clip(np.abs(np.asarray(y) / self.b), 0.0, 1.0)
        env = ((1.0 - u**self.p) * (1.0 - v**self.p)) ** self.q
        uu, vv = np.asarray(x) / self.a, np.asarray(y) / self.b
        mod = np.ones_like(env)
        for cu, cv, s, amp in self.bumps:
            mod = mod + amp * np.exp(-((uu - cu) ** 2 + (vv - cv) ** 2) / (2.0 * s * s))
        return self.h * env * np.maximum(mod, 0.3)

    @property
    def max_height(self) -> float:
        # conservative: the envelope peaks at 1 and the modulation at 1 + sum of positive bumps
        return float(self.h * (1.0 + np.clip(self.bumps[:, 3], 0, None).sum()))


def random_bag(length: float, width: float, thickness: float, rng: np.random.Generator, bump: float = 0.15,
               n_bumps: int = 4) -> BagShape:
    p = rng.uniform(2.5, 5.0)  # edge sharpness of the plateau
    q = rng.uniform(0.3, 0.6)  # puffiness
    bumps = np.column_stack([rng.uniform(-0.7, 0.7, n_bumps), rng.uniform(-0.7, 0.7, n_bumps),
                             rng.uniform(0.2, 0.45, n_bumps), rng.uniform(-bump, bump, n_bumps)])
    return BagShape(length / 2.0, width / 2.0, thickness, p, q, bumps)


def _grid_faces(nu: int, nv: int, index: np.ndarray, flip: bool, alt: np.ndarray | None = None) -> np.ndarray:
    """Two triangles per grid quad (a, b, c, d counter-clockwise seen from +z), split along a-c, or
    along b-d where `alt` (nu-1, nv-1) is set; winding reversed if `flip`."""
    a = index[:-1, :-1].ravel()
    b = index[1:, :-1].ravel()
    c = index[1:, 1:].ravel()
    d = index[:-1, 1:].ravel()
    alt = np.zeros(len(a), bool) if alt is None else np.asarray(alt).ravel()
    t1 = np.where(alt[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(alt[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    tris = np.concatenate([t1, t2])
    return tris[:, ::-1] if flip else tris


def bag_mesh(bag: BagShape, nu: int = BAG_NU, nv: int = BAG_NV) -> tuple[np.ndarray, np.ndarray]:
    """Watertight pillow mesh (vertices (V, 3) object frame, faces (F, 3)) of `bag`."""
    # cosine-spaced grid: denser near the seam, where the envelope changes fastest
    u = -np.cos(np.linspace(0.0, np.pi, nu))
    v = -np.cos(np.linspace(0.0, np.pi, nv))
    uu, vv = np.meshgrid(u, v, indexing="ij")
    x, y = uu * bag.a, vv * bag.b
    z = bag.height(x, y)
    border = np.zeros((nu, nv), bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    z[border] = 0.0
    top = np.stack([x, y, z], -1).reshape(-1, 3)
    top_idx = np.arange(nu * nv).reshape(nu, nv)
    inner = ~border
    bottom = np.stack([x[inner], y[inner], np.zeros(inner.sum())], -1)
    bot_idx = top_idx.copy()
    bot_idx[inner] = nu * nv + np.arange(inner.sum())
    # at the two corners where diagonal a-c would join two seam vertices, split along b-d instead,
    # otherwise top and bottom sheets share a degenerate triangle there
    alt = border[:-1, :-1] & border[1:, 1:]
    faces = np.concatenate([_grid_faces(nu, nv, top_idx, False, alt), _grid_faces(nu, nv, bot_idx, True, alt)])
    return np.concatenate([top, bottom]), faces.astype(np.int64)


def bag_label_mesh(bag_vertices: np.ndarray, lx: float, ly: float, shift: tuple[int, int] = (0, 0),
                   offset: float = 0.0015, nu: int = BAG_NU, nv: int = BAG_NV) -> tuple[np.ndarray, np.ndarray]:
    """A label conforming to a bag's top sheet: the block of top-grid cells nearest to lx x ly
    (metres) around the grid centre (moved by `shift` cells), each vertex lifted `offset` metres.

    Reusing the bag's own top-grid vertices makes every label triangle a vertical translate of a
    bag triangle, so the label lies exactly `offset` above the bag surface everywhere (a label
    interpolated from the analytic surface would dip below the triangulated one where it bulges).
    """
    top = np.asarray(bag_vertices[: nu * nv]).reshape(nu, nv, 3)
    ic, jc = nu // 2 + int(shift[0]), nv // 2 + int(shift[1])
    du = np.diff(top[:, jc, 0])[ic - 1: ic + 1].mean()  # local cell size along x / y
    dv = np.diff(top[ic, :, 1])[jc - 1: jc + 1].mean()
    hu = int(np.clip(round(lx / 2 / du), 1, ic - 1, ))
    hv = int(np.clip(round(ly / 2 / dv), 1, jc - 1))
    hu = min(hu, nu - 2 - ic)
    hv = min(hv, nv - 2 - jc)
    block = top[ic - hu: ic + hu + 1, jc - hv: jc + hv + 1] + np.array([0.0, 0.0, offset])
    n, m = block.shape[:2]
    faces = _grid_faces(n, m, np.arange(n * m).reshape(n, m), flip=False)
    return block.reshape(-1, 3), faces.astype(np.int64)
