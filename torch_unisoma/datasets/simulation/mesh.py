r"""Tetrahedral meshes of boxes and rectangular tubes, and point clouds of box tools."""
from __future__ import annotations

import numpy as np

__all__ = ["tube_mesh", "box_surface_points"]

# Kuhn split of a hex (corners indexed by (a, b, c) bits) into 6 tetrahedra along its diagonal.
_KUHN = (((1, 0, 0), (1, 1, 0)), ((1, 0, 0), (1, 0, 1)), ((0, 1, 0), (1, 1, 0)),
         ((0, 1, 0), (0, 1, 1)), ((0, 0, 1), (1, 0, 1)), ((0, 0, 1), (0, 1, 1)))


def _axis(outer: float, inner: float, cell: float) -> np.ndarray:
    """Coordinates from -outer to outer, with ±inner among them when there is a hole."""
    if inner <= 0:
        return np.linspace(-outer, outer, max(2, int(round(2 * outer / cell))) + 1)
    wall = max(1, int(round((outer - inner) / cell)))
    middle = max(2, int(round(2 * inner / cell)))
    return np.concatenate([np.linspace(-outer, -inner, wall + 1), np.linspace(-inner, inner, middle + 1)[1:-1],
                           np.linspace(inner, outer, wall + 1)])


def tube_mesh(outer: tuple[float, float], height: float, cell: float, hole: tuple[float, float] = (0.0, 0.0),
              centre: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    r"""Points [N, 3] and positively oriented tetrahedra [T, 4] of a box of half
    sizes ``outer`` in x, y and ``height`` in z (bottom at ``centre`` z), with a
    rectangular hole of half sizes ``hole`` through it along z (none when zero)."""
    xs, ys = _axis(outer[0], hole[0], cell), _axis(outer[1], hole[1], cell)
    zs = np.linspace(0.0, height, max(1, int(round(height / cell))) + 1)
    nx, ny, nz = len(xs), len(ys), len(zs)
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3) + np.asarray(centre)
    index = lambda i, j, k: (i * ny + j) * nz + k  # noqa: E731
    tets = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            cx, cy = 0.5 * (xs[i] + xs[i + 1]), 0.5 * (ys[j] + ys[j + 1])
            if abs(cx) < hole[0] and abs(cy) < hole[1]:
                continue
            for k in range(nz - 1):
                corner = lambda a, b, c: index(i + a, j + b, k + c)  # noqa: E731
                for p, q in _KUHN:
                    tets.append([corner(0, 0, 0), corner(*p), corner(*q), corner(1, 1, 1)])
    tets = np.asarray(tets)
    used = np.unique(tets)
    remap = np.full(len(grid), -1)
    remap[used] = np.arange(len(used))
    points, tets = grid[used], remap[tets]
    p = points[tets]
    volume = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    tets[volume < 0] = tets[volume < 0][:, [0, 2, 1, 3]]
    return points, tets


def box_surface_points(half: tuple[float, float, float], cell: float) -> np.ndarray:
    """Points [M, 3] on the surface of a box of half sizes ``half`` centred at 0, spacing about ``cell``."""
    axes = [np.linspace(-h, h, max(2, int(round(2 * h / cell)) + 1)) for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_surface = np.zeros(len(grid), dtype=bool)
    for d, h in enumerate(half):
        on_surface |= np.isclose(np.abs(grid[:, d]), h)
    return grid[on_surface]
