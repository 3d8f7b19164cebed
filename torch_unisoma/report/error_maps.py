r"""``error_map.png``: the paper's Figure 5 at a glance, each model's deformed solids
coloured by their displacement error beside the solver's."""
from __future__ import annotations

from typing import Optional, Sequence

import torch

from ..data.validate import MESH_EDGE
from .pyplot import pyplot

__all__ = ["error_map_panels", "plot_error_maps"]


def _exaggeration(pos: torch.Tensor, displacements: Sequence[torch.Tensor]) -> float:
    r"""The factor that draws the largest displacement at a tenth of the solid's extent,
    as ParaView's *Warp By Vector* would be set to make a small deformation visible;
    1 where it is visible already (or there is none)."""
    extent = float((pos.amax(0) - pos.amin(0)).norm()) if len(pos) else 0.0
    largest = max((float(u.norm(dim=1).max()) for u in displacements if len(u)), default=0.0)
    if largest <= 0 or extent <= 0 or largest >= 0.1 * extent:
        return 1.0
    factor = 0.1 * extent / largest
    return float(f"{factor:.1g}")               # a round number that reads in a title


def _wireframe(ax, points: torch.Tensor, edges: Optional[torch.Tensor]) -> None:
    if edges is None or edges.numel() == 0:
        return
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    segments = torch.stack([points[edges[0]], points[edges[1]]], dim=1).numpy()
    ax.add_collection3d(Line3DCollection(segments, colors="0.6", linewidths=0.3, alpha=0.5))


def error_map_panels(data, predictions: dict[str, torch.Tensor], columns: Sequence[int] = (0, 1, 2)) -> list[dict]:
    r"""The panels of one scene's row in :func:`plot_error_maps`: the solver's deformed
    solids, then each model's, as ``{"name", "points", "colour", "factor"}``. ``points``
    are the deformed positions (the displacement times ``factor``, the same for every
    panel of the row); ``colour`` is the size of the displacement for the target and of
    the displacement error for a model, in the data's units (the scene's metres over its
    ``length_scale``)."""
    store = data["deformable"]
    cols = list(columns)
    scale = float(getattr(data, "length_scale", None) or 1.0)        # metres per data unit
    pos = store.pos.detach().cpu()
    truth = store.y[:, cols].detach().cpu()
    guesses = {m: p[:, cols].detach().cpu() for m, p in predictions.items()}
    factor = _exaggeration(pos, [truth, *guesses.values()])
    panels = [{"name": "solver (target)", "points": pos + factor * truth, "colour": truth.norm(dim=1) / scale,
               "factor": factor}]
    panels += [{"name": m, "points": pos + factor * u, "colour": (u - truth).norm(dim=1) / scale, "factor": factor}
               for m, u in guesses.items()]
    return panels


def plot_error_maps(scenes: Sequence, predictions: dict[str, Sequence[torch.Tensor]], schema, path: str,
                    columns: Sequence[int] = (0, 1, 2), units: Optional[str] = None) -> str:
    r"""The paper's Figure 5 at a glance, in the data's units. One row per test scene: first
    the solver's deformed solids coloured by the size of their displacement, then each
    model's predicted deformed solids coloured by the size of its displacement error, on
    one colour scale for the models of a row so that they compare
    (:func:`error_map_panels`). The solids are drawn at their deformed positions with
    their mesh edges; where the displacement is too small to see it is exaggerated, by the
    factor in the titles, the same for target and predictions. ``units`` names the data's
    length unit (:attr:`SceneDataset.units`)."""
    plt = pyplot()
    models = list(predictions)
    label = units or "scene units"
    fig = plt.figure(figsize=(3.2 * (len(models) + 1), 3.0 * len(scenes)))
    for i, data in enumerate(scenes):
        panels = error_map_panels(data, {m: predictions[m][i] for m in models}, columns)
        edges = data[MESH_EDGE].edge_index.cpu() if MESH_EDGE in data.edge_types else None
        vmax = max((float(p["colour"].max()) for p in panels[1:] if len(p["colour"])), default=0.0) or 1.0
        # one box for the row, at the solids' own proportions, so that the shapes compare
        every = torch.cat([p["points"] for p in panels])
        low, high = every.amin(0), every.amax(0)
        extent = (high - low).clamp(min=1e-3 * float((high - low).max()) or 1.0)
        # limits from the clamped extent too: a flat or linear solid has an axis of zero width
        low, high = (low + high) / 2 - extent / 2, (low + high) / 2 + extent / 2
        for j, panel in enumerate(panels):
            ax = fig.add_subplot(len(scenes), len(panels), i * len(panels) + j + 1, projection="3d")
            ax.set_xlim(float(low[0]), float(high[0]))
            ax.set_ylim(float(low[1]), float(high[1]))
            ax.set_zlim(float(low[2]), float(high[2]))
            ax.set_box_aspect(extent.tolist())
            shape, colour = panel["points"], panel["colour"].numpy()
            _wireframe(ax, shape, edges)
            top = vmax if j else (float(colour.max()) if len(colour) else 0.0) or 1.0
            sc = ax.scatter(shape[:, 0], shape[:, 1], shape[:, 2], c=colour, cmap="viridis", vmin=0, vmax=top, s=4)
            exaggerated = f", displacement ×{panel['factor']:g}" if panel["factor"] != 1 else ""
            ax.set_title(f"{panel['name']}, scene {i}{exaggerated}", fontsize=8)
            ax.set_axis_off()
            if j == 0:
                fig.colorbar(sc, ax=ax, shrink=0.6, fraction=0.04, pad=0.02, label=f"|displacement| [{label}]")
            elif j == len(panels) - 1:
                fig.colorbar(sc, ax=ax, shrink=0.6, fraction=0.04, pad=0.02,
                             label=f"|displacement error| [{label}]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
