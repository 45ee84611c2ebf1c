"""plan3d.png: three orthogonal world slices through a risk volume with the plan drawn on them,
and the curvature along the selected path (the 3-D twin of figures.plan_figure, drawn with its
helpers: the same grey levels, status colours, markers and atomic saving).

Slices are planes of the world frame of `planner.frame3d` (NIfTI RAS+ mm), not voxel planes: the
volume is resampled through its affine (nearest voxel, so the six levels stay six levels), so an
oblique or flipped volume shows in the same orientation as an axis-aligned one. Axial looks down
on x (right) and y (anterior), coronal on x and z (superior), sagittal on y and z; the paths are
projected orthogonally onto each plane.
"""

from dataclasses import dataclass

import numpy as np
from matplotlib.lines import Line2D
from scipy.ndimage import map_coordinates

from planner.frame3d import VoxelGrid
from planner.names import FEASIBLE, STATUSES
from planner.riskmap import AVOID
from planner.volume import RiskVolume
from sting_sim.figures import SELECTED_COLOUR, STATUS_COLOURS, draw_levels, drawable, new_figure, save_figure

AXIS_NAMES = ("x [mm] (right +)", "y [mm] (anterior +)", "z [mm] (superior +)")
SLICES = (("axial", 2), ("coronal", 1), ("sagittal", 0))  # name, the world axis held fixed
INFEASIBLE_COLOUR = STATUS_COLOURS["collision"]  # a candidate given only as infeasible


@dataclass(frozen=True)
class Candidate3D:
    """A candidate centreline to draw: `p` (N, 3) world [mm] and its status (one of
    planner.names.STATUSES), or just whether it is feasible (True / False)."""

    p: np.ndarray
    status: str | bool

    @property
    def feasible(self) -> bool:
        return self.status is True or self.status == FEASIBLE

    @property
    def label(self) -> str:
        """The status name, or "feasible" / "infeasible" for a bare flag."""
        if isinstance(self.status, (bool, np.bool_)):
            return FEASIBLE if self.status else "infeasible"
        return self.status


def as_candidates(candidates) -> list[Candidate3D]:
    """Candidate3D items from Candidate3D or (p (N, 3) world [mm], status-or-feasible) pairs."""
    out = []
    for c in candidates:
        c = c if isinstance(c, Candidate3D) else Candidate3D(np.asarray(c[0], float), c[1])
        if not isinstance(c.status, (bool, np.bool_)) and c.status not in STATUSES:
            raise ValueError(f"a candidate's status is a bool or one of {STATUSES}, got {c.status!r}")
        out.append(c)
    return out


def candidate_colour(c: Candidate3D) -> str:
    return STATUS_COLOURS.get(c.label, INFEASIBLE_COLOUR)


def world_box(grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) world corner [mm] (3,) of the box holding every voxel of `grid`."""
    corners = np.array(np.meshgrid(*[[-0.5, n - 0.5] for n in grid.shape], indexing="ij")).reshape(3, -1).T
    world = grid.voxel_to_world(corners)
    return world.min(axis=0), world.max(axis=0)


def world_slice(volume: RiskVolume, axis: int, at_mm: float, spacing_mm: float | None = None):
    """The levels on the world plane {axis = at_mm}: (image (rows, cols) uint8, row 0 at the
    bottom, extent (left, right, bottom, top) [mm], (horizontal, vertical) world axes). Pixels are
    `spacing_mm` (default the smallest voxel size) apart over the volume's world box; each takes
    its nearest voxel, and pixels outside the volume show as Avoid (outside the head)."""
    grid = volume.grid
    spacing = float(spacing_mm or grid.voxel_sizes_mm.min())
    lo, hi = world_box(grid)
    h, v = (a for a in range(3) if a != axis)
    us = np.arange(lo[h] + spacing / 2, hi[h], spacing)
    vs = np.arange(lo[v] + spacing / 2, hi[v], spacing)
    points = np.empty((len(vs), len(us), 3))
    points[..., h], points[..., v], points[..., axis] = us[None, :], vs[:, None], at_mm
    flat = points.reshape(-1, 3)
    voxels = grid.world_to_voxel(flat)
    image = map_coordinates(volume.levels, voxels.T, order=0, mode="nearest")
    image[~grid.contains(flat)] = AVOID
    extent = (us[0] - spacing / 2, us[-1] + spacing / 2, vs[0] - spacing / 2, vs[-1] + spacing / 2)
    return image.reshape(len(vs), len(us)).astype(np.uint8), extent, (h, v)


def _draw_slice(ax, volume, axis, centre, candidates, selected_p, start, target) -> None:
    image, extent, (h, v) = world_slice(volume, axis, centre[axis])
    draw_levels(ax, image, extent, origin="lower")
    ax.axvline(centre[h], color="#ff66cc", lw=0.6, ls=":")  # where the other two slices cut this one
    ax.axhline(centre[v], color="#ff66cc", lw=0.6, ls=":")
    for c in sorted(candidates, key=lambda c: c.feasible):
        ax.plot(c.p[:, h], c.p[:, v], color=candidate_colour(c), lw=0.7, alpha=0.75)
    if selected_p is not None:
        ax.plot(selected_p[:, h], selected_p[:, v], color=SELECTED_COLOUR, lw=2.4)
    ax.plot(start[h], start[v], marker="o", color="white", mec="black", ms=8)
    ax.plot(target[h], target[v], marker="*", color="yellow", mec="black", ms=14)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel(AXIS_NAMES[h])
    ax.set_ylabel(AXIS_NAMES[v])
    ax.set_aspect("equal")


def _legend(ax, candidates, selected: bool) -> None:
    labels = [c.label for c in candidates]
    order = list(STATUS_COLOURS) + ["infeasible"]
    handles = [Line2D([], [], color=STATUS_COLOURS.get(s, INFEASIBLE_COLOUR), label=f"{s} ({labels.count(s)})")
               for s in sorted(set(labels), key=order.index)]
    if selected:
        handles.append(Line2D([], [], color=SELECTED_COLOUR, lw=2.4, label="selected"))
    handles += [Line2D([], [], marker="o", color="white", mec="black", ls="", label="entry"),
                Line2D([], [], marker="*", color="yellow", mec="black", ms=12, ls="", label="target")]
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)


def _draw_profile(ax, s, values, bound, label, bound_label, components=None) -> None:
    if components is not None:
        for comp, name, colour in zip(components.T, ("1", "2"), ("#1f77b4", "#ff7f0e")):
            ax.plot(s, comp, color=colour, lw=0.9, alpha=0.8, label=f"{label}{name}")
    ax.plot(s, values, color="black", lw=2.0, label=f"|{label}|")
    if bound is not None:
        ax.axhline(bound, color="k", ls="--", lw=1, label=bound_label)
        if components is not None:
            ax.axhline(-bound, color="k", ls="--", lw=1)
    top = 1.15 * max(bound or 0.0, float(np.max(values)) if len(values) else 0.0) or 1.0
    ax.set_ylim(-top if components is not None else 0.0, top)
    ax.set_xlabel("arc length s [mm]")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)


def _norm_and_components(values):
    """(|v| (N,), components (N, 2) or None) of a profile given as (N,) norms or (N, 2) components."""
    values = np.asarray(values, float)
    if values.ndim == 2:
        return np.linalg.norm(values, axis=1), values
    return np.abs(values), None


def plan3d_figure(volume: RiskVolume, s, p, kappa, candidates, start, target, out_path, title: str = "",
                  kappa_max: float | None = None, dkappa=None, dkappa_max: float | None = None,
                  slice_at=None, run_id: str | None = None) -> None:
    """plan3d.png: axial, coronal and sagittal world slices through `slice_at` (default the
    target) with the risk levels in grey, every candidate projected thin in its status colour,
    the selected path bold, entry and target marked; below, |kappa|(s) against kappa_max and, if
    given, |dkappa/ds|(s) against dkappa_max. Saved atomically (InputError if it cannot be written).

    s (N,) [mm] and p (N, 3) world [mm]: the selected path's samples (p None when no candidate
    was selected; then s and kappa are not drawn either); kappa: (N,) |kappa| or (N, 2)
    (kappa1, kappa2) [1/mm]; dkappa: the same for dkappa/ds [1/mm^2]; candidates: Candidate3D or
    (p (M, 3) [mm], status or feasible flag) items; start, target: world points [mm] (the
    first three entries of `start`)."""
    candidates = as_candidates(candidates)
    start, target = np.asarray(start, float)[:3], np.asarray(target, float)[:3]
    centre = target if slice_at is None else np.asarray(slice_at, float)
    selected_p = None if p is None else np.asarray(p, float)
    fig, axes = new_figure(2, 3, (16, 10.5), dict(left=0.05, right=0.98, bottom=0.06, top=0.93, wspace=0.22,
                                                   hspace=0.25), gridspec_kw={"height_ratios": [1.35, 1]})
    for ax, (name, axis) in zip(axes[0], SLICES):
        _draw_slice(ax, volume, axis, centre, candidates, selected_p, start, target)
        ax.set_title(f"{name}, {'xyz'[axis]} = {centre[axis]:.1f} mm", fontsize=10)
    _legend(axes[0, 0], candidates, selected_p is not None)
    grid_spec = axes[1, 0].get_gridspec()
    for ax in axes[1, :2]:
        ax.remove()
    ax_k = fig.add_subplot(grid_spec[1, :2])
    ax_dk = axes[1, 2]
    if selected_p is not None:
        norm, comps = _norm_and_components(kappa)
        _draw_profile(ax_k, s, norm, kappa_max, "kappa",
                      None if kappa_max is None else f"kappa_max planned at, {kappa_max:.4g} /mm", comps)
        if dkappa is not None:
            norm, comps = _norm_and_components(dkappa)
            _draw_profile(ax_dk, s, norm, dkappa_max, "dkappa/ds", "dkappa_max", comps)
    ax_k.set_ylabel("curvature [1/mm]")
    ax_k.set_title("curvature along the selected path", fontsize=10)
    ax_dk.set_ylabel("curvature rate [1/mm^2]")
    ax_dk.set_title("curvature rate along the selected path" if dkappa is not None else "(no curvature rate given)",
                    fontsize=10)
    fig.suptitle(drawable(title) or "3-D plan: world slices through the target")
    save_figure(fig, out_path, run_id)


def tracking3d_figure(log, reference, probe, speed: float, out_path, title: str = "", run_id: str | None = None) -> None:
    """tracking3d.png: along the insertion depth v t [mm], the lateral error to the planned path,
    the executed |kappa| against the planned |kappa|(s) and kappa_max, and both offset rates
    against their limit. log: sting_sim.run3d.SimLog3D; reference: controllers.reference3d.PathReference3D."""
    depth = log.t * speed
    lateral = reference.lateral_errors(log.p)
    fig, (ax_e, ax_k, ax_r) = new_figure(3, 1, (9, 8.5), sharex=True)
    ax_e.plot(depth, lateral, color="#1f77b4")
    ax_e.axhline(probe.control_error_mm, color="#d62728", ls="--", lw=1, label="control-error budget")
    ax_e.set_ylabel("lateral error [mm]")
    ax_e.set_yscale("symlog", linthresh=1e-4)
    ax_e.set_title(title or "3-D closed-loop tracking")
    planned = np.hypot(*np.array([np.interp(np.clip(depth, 0, reference.length), reference.s, k)
                                  for k in reference.kappa.T]))
    ax_k.plot(depth, planned, color="0.5", lw=1.2, ls=":", label="planned |kappa|(s)")
    ax_k.plot(depth, log.kappa_norm, color="#2ca02c", lw=1.2, label="executed (true) |kappa|")
    ax_k.axhline(probe.kappa_max_per_mm, color="k", ls="--", lw=1, label=f"probe limit, {probe.kappa_max_per_mm:.4g} /mm")
    ax_k.set_ylabel("|curvature| [1/mm]")
    rmax = probe.offset_rate_max_mm_s
    ax_r.plot(depth, log.offset_rate1, color="#9467bd", lw=1, label="offset 1 rate")
    ax_r.plot(depth, log.offset_rate2, color="#8c564b", lw=1, label="offset 2 rate")
    ax_r.axhline(rmax, color="k", ls="--", lw=1, label="±offset-rate limit")
    ax_r.axhline(-rmax, color="k", ls="--", lw=1)
    ax_r.set_ylabel("offset rate [mm/s]")
    ax_r.set_xlabel("insertion depth v t [mm]")
    for ax in (ax_e, ax_k, ax_r):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    save_figure(fig, out_path, run_id)
