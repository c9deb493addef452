"""Pictures of worlds and paths: a top view, plus a side view for 3D worlds.

Drawn as the dissertation's figures are (obstacles filled, start and goal marked, one
line per path) so results can be compared by eye.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from mapping.world import Box, Cylinder, Sphere, World  # noqa: E402

_PATH_STYLES = {
    "raw": dict(color="tab:orange", lw=1.0, ls="--", alpha=0.9),
    "smoothed": dict(color="tab:blue", lw=2.0),
}


def _draw_obstacles(ax, world: World, axes: tuple[int, int]) -> None:
    a, b = axes
    style = dict(facecolor="0.45", edgecolor="0.2", lw=0.5, alpha=0.55)
    for o in world.obstacles:
        if isinstance(o, Box):
            ax.add_patch(Rectangle((o.min[a], o.min[b]), o.max[a] - o.min[a], o.max[b] - o.min[b], **style))
        elif isinstance(o, Cylinder):
            if axes == (0, 1):
                ax.add_patch(Circle((o.center[0], o.center[1]), o.radius, **style))
            else:  # side view: a rectangle from bottom to top
                ax.add_patch(Rectangle((o.center[a] - o.radius, o.z[0]), 2 * o.radius, o.z[1] - o.z[0], **style))
        elif isinstance(o, Sphere):
            ax.add_patch(Circle((o.center[a], o.center[b]), o.radius, **style))
    for d in world.dynamic_obstacles:
        centre = d.shape.center if isinstance(d.shape, Sphere) else d.shape.center
        if len(centre) > max(a, b):
            ax.add_patch(Circle((centre[a], centre[b]), d.shape.radius, facecolor="tab:red", alpha=0.4))
            ax.annotate("", xy=(centre[a] + d.velocity_m_s[a], centre[b] + d.velocity_m_s[b]),
                        xytext=(centre[a], centre[b]), arrowprops=dict(arrowstyle="->", color="tab:red"))


def plot_world(world: World, paths: dict[str, np.ndarray], out_png: str | Path, title: str = "") -> Path:
    """Draw `world` with each labelled path (N, dims) and save a PNG; returns its path."""
    views = [((0, 1), "x (east) [m]", "y (north) [m]")]
    if world.dims == 3:
        views.append(((0, 2), "x (east) [m]", "z (up) [m]"))
    extent = world.bounds_max - world.bounds_min
    width = 10.0
    heights = [width * extent[b] / extent[a] for (a, b), _, _ in views]
    fig, axs = plt.subplots(len(views), 1, figsize=(width, min(sum(heights) + 1.2, 14)),
                            gridspec_kw=dict(height_ratios=heights), squeeze=False)
    for ax, ((a, b), xlabel, ylabel) in zip(axs[:, 0], views):
        _draw_obstacles(ax, world, (a, b))
        for label, pts in paths.items():
            pts = np.asarray(pts)
            if len(pts):
                ax.plot(pts[:, a], pts[:, b], label=f"{label} ({_length(pts):.2f} m)",
                        **_PATH_STYLES.get(label, dict(lw=1.5)))
        ax.plot(world.start[a], world.start[b], "o", color="tab:green", ms=8, label="start")
        ax.plot(world.goal[a], world.goal[b], "*", color="tab:red", ms=12, label="goal")
        ax.set_xlim(world.bounds_min[a], world.bounds_max[a])
        ax.set_ylim(world.bounds_min[b], world.bounds_max[b])
        ax.set_aspect("equal")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, lw=0.3, alpha=0.5)
    axs[0, 0].legend(loc="upper left", fontsize=8, framealpha=0.8)
    if title:
        axs[0, 0].set_title(title)
    return _save(fig, out_png)


def _save(fig, out_png):
    """Save as PNG to a path (folders made) or to a binary file object."""
    fig.tight_layout()
    if hasattr(out_png, "write"):
        fig.savefig(out_png, dpi=110, format="png")
        plt.close(fig)
        return out_png
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _length(pts: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0


def plot_voxel_map(vmap, out_png: str | Path, world: World | None = None, path: np.ndarray | None = None,
                   title: str = "", floor_m: float = 0.15) -> Path:
    """Top view: occupied columns coloured by their highest voxel (the floor, below
    `floor_m`, left out so it does not hide everything), observed space in grey, unknown
    white; the world's obstacles outlined and a flown path, for context."""
    occupied = vmap.occupied_grid().occupied.copy()
    z_centres = vmap.origin_m[2] + (np.arange(occupied.shape[2]) + 0.5) * vmap.resolution_m
    occupied[:, :, z_centres < floor_m] = False
    known = vmap.known_grid()
    res = vmap.resolution_m
    top = np.where(occupied.any(axis=2), (occupied.shape[2] - 1 - np.argmax(occupied[:, :, ::-1], axis=2)) * res
                   + vmap.origin_m[2], np.nan)
    seen = known.any(axis=2)
    lo, hi = vmap.origin_m, vmap.bounds_max_m
    extent = (lo[0], hi[0], lo[1], hi[1])
    width = 10.0
    fig, ax = plt.subplots(figsize=(width, width * (hi[1] - lo[1]) / (hi[0] - lo[0]) + 1.0))
    ax.imshow(np.where(seen, 1.0, 0.0).T, origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=4, alpha=0.6)
    im = ax.imshow(top.T, origin="lower", extent=extent, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, shrink=0.8, label="highest occupied voxel [m]")
    if world is not None:
        style = dict(fill=False, edgecolor="tab:red", lw=0.8, alpha=0.8)
        for o in world.obstacles:
            if isinstance(o, Box):
                ax.add_patch(Rectangle((o.min[0], o.min[1]), o.max[0] - o.min[0], o.max[1] - o.min[1], **style))
            elif isinstance(o, (Cylinder, Sphere)):
                ax.add_patch(Circle((o.center[0], o.center[1]), o.radius, **style))
    if path is not None and len(path):
        ax.plot(path[:, 0], path[:, 1], color="white", lw=1.5, label="camera path")
        ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title(title or "voxel map: occupied (colour), observed (grey), unknown (white)")
    return _save(fig, out_png)
