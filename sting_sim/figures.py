"""Figures (matplotlib's Agg canvas, without pyplot): plan.png, the weights comparison,
tracking.png, montecarlo.png. Saved atomically, each drawn once (a fixed layout, no "tight"
bounding box, which draws the figure twice) and encoded by OpenCV; many paths of one kind are one
LineCollection, not one Line2D each."""

import struct
import zlib
from functools import lru_cache

import cv2
import matplotlib
import numpy as np
from matplotlib import font_manager, ft2font
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from planner.io import atomic_write_bytes
from planner.names import FEASIBLE, STATUSES

STATUS_COLOURS = dict(zip(STATUSES, ["#2ca02c", "#ff7f0e", "#e6c300", "#d62728", "#7f7f7f"]))
SELECTED_COLOUR = "#00e5ff"
PNG_DPI = 110
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 2] + (  # the filter option is OpenCV >= 4.11's
    [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE] if hasattr(cv2, "IMWRITE_PNG_FILTER") else [])


def new_figure(rows: int, cols: int, figsize, margins: dict | None = None, **subplot_kw):
    """A figure on an Agg canvas and its axes: fixed `margins` (matplotlib's subplots_adjust
    fractions), or matplotlib's constrained layout, which measures every label (0.1 s more)."""
    fig = Figure(figsize=figsize, layout=None if margins else "constrained")
    FigureCanvasAgg(fig)
    if margins:
        fig.subplots_adjust(**margins)
    return fig, fig.subplots(rows, cols, **subplot_kw)


@lru_cache(maxsize=1)
def _font_codepoints() -> frozenset[int]:
    font = ft2font.FT2Font(font_manager.findfont(font_manager.FontProperties()))
    return frozenset(font.get_charmap())


def drawable(text: str) -> str:
    """User text (a scenario name) as matplotlib draws it without complaint: characters the
    font lacks become '?' (matplotlib would warn on stderr), and '$' is not taken as mathtext."""
    codepoints = _font_codepoints()
    return "".join(c if ord(c) in codepoints else "?" for c in text).replace("$", r"\$")


def save_figure(fig, path, run_id: str | None = None) -> None:
    """Draw once at PNG_DPI and save as an 8-bit RGB PNG atomically; `run_id` goes into the PNG's
    Description text (to tell which command drew it). OpenCV encodes it (zlib level 2, rows
    unfiltered, which suits a plot's flat areas) in about a fifth of the time matplotlib's
    savefig takes through Pillow with an alpha channel, which is opaque white here anyway."""
    fig.set_dpi(PNG_DPI)
    fig.canvas.draw()
    bgr = cv2.cvtColor(np.asarray(fig.canvas.buffer_rgba()), cv2.COLOR_RGBA2BGR)
    ok, png = cv2.imencode(".png", bgr, PNG_PARAMS)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {path} as PNG")
    text = {"Software": f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/"}
    if run_id:
        text["Description"] = f"sting-sim run {run_id}"
    atomic_write_bytes(path, png_with_metadata(png.tobytes(), text, PNG_DPI))


def png_with_metadata(png: bytes, text: dict, dpi: float) -> bytes:
    """`png` with a pHYs chunk (`dpi`) and one tEXt chunk per `text` item (Latin-1 key and value)
    inserted after its IHDR chunk, as matplotlib's savefig writes them."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    px_per_m = round(dpi / 0.0254)
    extra = chunk(b"pHYs", struct.pack(">IIB", px_per_m, px_per_m, 1))
    extra += b"".join(chunk(b"tEXt", k.encode("latin-1") + b"\0" + v.encode("latin-1", "replace"))
                      for k, v in text.items())
    end_of_ihdr = 8 + 4 + 4 + 13 + 4  # signature, then IHDR's length, type, 13 data bytes and CRC
    return png[:end_of_ihdr] + extra + png[end_of_ihdr:]


def draw_levels(ax, levels, extent, origin: str = "upper") -> None:
    """Risk levels (uint8 image) in grey, black Accessible .. white Avoid, over `extent` (left,
    right, bottom, top) [mm]; `origin` "upper" when row 0 is the top (PNG order), "lower" when
    it is the bottom."""
    ax.imshow(levels, cmap="gray", vmin=0, vmax=255, extent=extent, interpolation="nearest", origin=origin)


def draw_map(ax, riskmap, field_, window=None) -> None:
    """Risk levels in grey (black Accessible .. white Avoid), the configuration-space outline
    (Avoid dilated by D_c) dashed, mm axes; `window` = (x0, x1, y0, y1) mm zooms in."""
    draw_levels(ax, riskmap.levels, riskmap.grid.extent_mm())
    x, y = riskmap.grid.pixel_centre(*np.mgrid[0 : riskmap.levels.shape[0], 0 : riskmap.levels.shape[1]])
    ax.contour(x, y, field_.cspace.astype(float), levels=[0.5], colors="#ff66cc", linewidths=0.8,
               linestyles="--")
    if window:
        ax.set_xlim(window[0], window[1])
        ax.set_ylim(window[2], window[3])
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal")


def _window(result, margin=20.0, entries=(), samples=None):
    """(x0, x1, y0, y1) [mm]: a square around entry, target, `entries` and every candidate's
    `samples` (default: sampled every 2 mm), with `margin`."""
    samples = candidate_samples(result, 2.0) if samples is None else samples
    xs, ys = [result.query.start[0], result.query.target[0]], [result.query.start[1], result.query.target[1]]
    xs += [e.x for e in entries]
    ys += [e.y for e in entries]
    for smp in samples.values():
        xs += [smp.x.min(), smp.x.max()]
        ys += [smp.y.min(), smp.y.max()]
    x0, x1, y0, y1 = min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin
    half = max(x1 - x0, y1 - y0) / 2
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return cx - half, cx + half, cy - half, cy + half


def candidate_samples(result, ds: float = 1.0) -> dict:
    """{candidate index: PathSamples every <= `ds` mm} of the candidates that have a path, sampled
    once for every panel that draws them."""
    return {i: c.path.sample(ds) for i, c in enumerate(result.candidates) if c.path is not None}


def _status_lines(result, samples, xy, lw=0.8, alpha=0.75, feasible_on_top=True):
    """One LineCollection (one draw call, not one Line2D per candidate) of every sampled candidate
    coloured by status, in candidate order or with the feasible ones last (on top); `xy(smp)` ->
    (u, v) picks the coordinates."""
    order = sorted(samples, key=lambda i: result.candidates[i].status == FEASIBLE) if feasible_on_top else samples
    lines = [np.column_stack(xy(samples[i])) for i in order]
    colours = [STATUS_COLOURS[result.candidates[i].status] for i in order]
    return LineCollection(lines, colors=colours, linewidths=lw, alpha=alpha)


def draw_candidates(ax, result, bold_selected=True, samples=None) -> None:
    """Every candidate coloured by status (feasible ones drawn last, on top), the selected one
    bold, start and target marked; `samples` as from candidate_samples (default: every 1 mm)."""
    samples = candidate_samples(result) if samples is None else samples
    ax.add_collection(_status_lines(result, samples, lambda smp: (smp.x, smp.y)), autolim=False)
    chosen = result.selected_candidate
    if chosen is not None and bold_selected:
        smp = chosen.path.sample(0.5)
        ax.plot(smp.x, smp.y, color=SELECTED_COLOUR, lw=2.6)
    q = result.query
    ax.plot(*q.start[:2], marker="o", color="white", mec="black", ms=8)
    ax.annotate("", xy=(q.start[0] + 8 * np.cos(q.start[2]), q.start[1] + 8 * np.sin(q.start[2])),
                xytext=q.start[:2], arrowprops=dict(arrowstyle="->", color="white", lw=1.5))
    ax.plot(*q.target[:2], marker="*", color="yellow", mec="black", ms=14)


def _legend(ax, result, extra=()):
    present = sorted({c.status for c in result.candidates}, key=list(STATUS_COLOURS).index)
    handles = [Line2D([], [], color=STATUS_COLOURS[s], label=f"{s} ({sum(c.status == s for c in result.candidates)})")
               for s in present]
    if result.selected is not None:
        handles.append(Line2D([], [], color=SELECTED_COLOUR, lw=2.6, label="selected"))
    handles += [Line2D([], [], color="#ff66cc", ls="--", label="C-space (Avoid + D_c)"),
                Line2D([], [], marker="o", color="white", mec="black", ls="", label="entry"),
                Line2D([], [], marker="*", color="yellow", mec="black", ms=12, ls="", label="target"), *extra]
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)


def draw_entries(ax, entries) -> list:
    """Entry points of an entry search coloured by their best eq. 10 cost (the best drawn on
    top, with a colour bar), infeasible ones as grey crosses; returns legend handles."""
    bad = [e for e in entries if not e.feasible]
    good = sorted((e for e in entries if e.feasible), key=lambda e: -e.best_cost)
    handles = []
    if bad:
        ax.plot([e.x for e in bad], [e.y for e in bad], ls="", marker="x", color="0.6", ms=5, mew=1.2, zorder=4)
        handles.append(Line2D([], [], ls="", marker="x", color="0.6", label=f"infeasible entry ({len(bad)})"))
    if good:
        dots = ax.scatter([e.x for e in good], [e.y for e in good], c=[e.best_cost for e in good], cmap="viridis",
                          s=26, edgecolors="black", linewidths=0.4, zorder=5)
        ax.figure.colorbar(dots, ax=ax, orientation="horizontal", shrink=0.7, pad=0.1, aspect=40,
                           label="entry's best eq. 10 cost (one scale over all entries)")
        handles.append(Line2D([], [], ls="", marker="o", color="#21918c", mec="black",
                              label=f"feasible entry ({len(good)})"))
    return handles


def plan_figure(result, riskmap, field_, path, title="", entries=None, run_id: str | None = None) -> None:
    """plan.png: the map with all candidates (paper Fig. 3 and 5) and kappa(s) against +-kappa_max.
    With `entries` (planner.entry.Entry items of an entry search; `result` is the selected
    entry's) the entry points are drawn too, coloured by their best cost."""
    fig, (ax_map, ax_k) = new_figure(1, 2, (13, 6), dict(left=0.06, right=0.98, bottom=0.09, top=0.94, wspace=0.15),
                                     gridspec_kw={"width_ratios": [1.1, 1]})
    samples = candidate_samples(result)
    draw_map(ax_map, riskmap, field_, _window(result, entries=entries or (), samples=samples))
    draw_candidates(ax_map, result, samples=samples)
    _legend(ax_map, result, draw_entries(ax_map, entries) if entries else ())
    _title(ax_map, drawable(title) or "candidates and selected path")
    kmax = result.query.kappa_max
    ax_k.add_collection(_status_lines(result, samples, lambda smp: (smp.s, smp.kappa), alpha=0.7,
                                      feasible_on_top=False))
    chosen = result.selected_candidate
    if chosen is not None:
        smp = chosen.path.sample(0.5)
        ax_k.plot(smp.s, smp.kappa, color="black", lw=2.2, label=f"selected (order {chosen.order})")
    ax_k.axhline(kmax, color="k", ls="--", lw=1)
    ax_k.axhline(-kmax, color="k", ls="--", lw=1, label=f"±kappa_max planned at, {kmax:.4g} /mm")
    ax_k.autoscale_view()
    ax_k.set_ylim(-2.2 * kmax, 2.2 * kmax)
    ax_k.set_xlabel("arc length s [mm]")
    ax_k.set_ylabel("curvature kappa [1/mm]")
    _title(ax_k, "curvature along each candidate")
    ax_k.legend(loc="lower left", fontsize=8)
    ax_k.grid(alpha=0.3)
    save_figure(fig, path, run_id)


def _title(ax, text: str, **kwargs) -> None:
    """An axes title at a fixed height: nothing is drawn above these axes, and matplotlib would
    otherwise measure every tick label to place it (a tenth of plan.png's drawing time)."""
    ax.set_title(text, y=1.0, **kwargs)


def weights_figure(results, riskmap, field_, path) -> None:
    """The paper's Fig. 6: the selected path under three weightings, side by side (`results`:
    (label, PlanResult) pairs of one fan re-selected, so that they share its candidates' paths)."""
    fig, axes = new_figure(1, len(results), (5.2 * len(results), 5.4))
    samples = candidate_samples(results[0][1])  # the variants re-select one fan: the same paths
    for ax, (label, result) in zip(np.atleast_1d(axes), results):
        draw_map(ax, riskmap, field_, _window(result, samples=samples))
        draw_candidates(ax, result, samples=samples)
        chosen = result.selected_candidate
        detail = "none feasible" if chosen is None else (
            f"L {chosen.length:.1f} mm, clearance {chosen.min_clearance_mm:.1f} mm, risk {chosen.risk:.1f}")
        ax.set_title(f"{label}\n{detail}", fontsize=9)
    save_figure(fig, path)


def tracking_figure(log, reference, probe, speed, path, title="") -> None:
    """tracking.png: lateral error, curvature against +-kappa_max, and offset rate against its
    limit, along the insertion depth v t [mm]. With on-line replanning, errors and the planned
    curvature are those of the path followed at each sample, and the replans are dashed verticals
    (grey where the path was kept)."""
    from sting_sim.scoring import lateral_errors, reference_segments

    depth = log.t * speed
    segments = reference_segments(reference, log.replans)
    lateral = lateral_errors(log, segments)
    fig, (ax_e, ax_k, ax_r) = new_figure(3, 1, (9, 8.5), sharex=True)
    ax_e.plot(depth, lateral, color="#1f77b4")
    ax_e.axhline(probe.control_error_mm, color="#d62728", ls="--", lw=1, label="control-error budget")
    ax_e.set_ylabel("lateral error [mm]")
    ax_e.set_yscale("symlog", linthresh=1e-4)
    ax_e.legend(loc="upper left", fontsize=8)
    ax_e.set_title(title or "closed-loop tracking")
    kmax = probe.kappa_max_per_mm
    planned = np.empty(len(depth))
    bounds = [t for t, _ in segments[1:]] + [np.inf]
    for (t0, ref), t1 in zip(segments, bounds):  # progress on each path ~ depth since its start
        mine = (log.t >= t0 - 1e-12) & (log.t < t1 - 1e-12)
        d0 = depth[mine][0] if mine.any() else 0.0
        planned[mine] = ref.path.kappa(np.clip(depth[mine] - d0, 0, ref.length))
    ax_k.plot(depth, planned, color="0.5", lw=1.2, ls=":", label="planned kappa(s)")
    ax_k.plot(depth, log.kappa, color="#2ca02c", lw=1.2, label="executed (true) kappa")
    ax_k.axhline(kmax, color="k", ls="--", lw=1, label=f"±probe limit, {kmax:.4g} /mm")
    ax_k.axhline(-kmax, color="k", ls="--", lw=1)
    ax_k.set_ylabel("curvature [1/mm]")
    ax_k.legend(loc="lower left", fontsize=8)
    rmax = probe.offset_rate_max_mm_s
    ax_r.plot(depth, log.offset_rate, color="#9467bd", lw=1)
    ax_r.axhline(rmax, color="k", ls="--", lw=1, label="±offset-rate limit")
    ax_r.axhline(-rmax, color="k", ls="--", lw=1)
    ax_r.set_ylabel("offset rate [mm/s]")
    ax_r.set_xlabel("insertion depth v t [mm]")
    ax_r.legend(loc="lower left", fontsize=8)
    for ax in (ax_e, ax_k, ax_r):
        ax.grid(alpha=0.3)
        for r in log.replans:
            ax.axvline(r["inserted_mm"], color="#ff7f0e" if r["status"] == "replanned" else "0.6", ls="--", lw=0.8)
    if log.replans:
        ax_e.plot([], [], color="#ff7f0e", ls="--", lw=0.8, label="replan")
        ax_e.legend(loc="upper left", fontsize=8)
    save_figure(fig, path)


def _finite(values) -> np.ndarray:
    """The finite values (a run that left the map early may score inf or NaN)."""
    v = np.array(values, float)
    return v[np.isfinite(v)]


def montecarlo_figure(rows, per_controller, path, budget_mm: float) -> None:
    """montecarlo.png: histograms of final error (against the control-error budget [mm]),
    tracking error and clearance per controller, and success rates with their Wilson 95 %
    intervals."""
    names = list(per_controller)
    colours = dict(zip(names, ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd"]))
    fig, axes = new_figure(2, 2, (12, 8.5))
    panels = [("final_position_error_mm", "final position error [mm]", budget_mm),
              ("max_tracking_error_mm", "max tracking error [mm]", None),
              ("min_clearance_mm", "minimum clearance [mm]", None)]
    for ax, (key, label, budget) in zip(axes.ravel(), panels):
        values = [_finite([r[key] for r in rows if r.get("arm", r["controller"]) == n and key in r]) for n in names]
        finite = np.concatenate(values) if any(len(v) for v in values) else np.zeros(1)
        bins = np.linspace(finite.min(), finite.max() + 1e-9, 30)
        for n, v in zip(names, values):
            ax.hist(v, bins=bins, alpha=0.55, color=colours[n], label=n)
        if budget is not None:
            ax.axvline(budget, color="k", ls="--", lw=1, label=f"{budget:g} mm budget")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    ax = axes[1, 1]
    rates = [per_controller[n]["success_rate"] or 0.0 for n in names]
    lo = [max(0.0, r - per_controller[n]["wilson95"][0]) for n, r in zip(names, rates)]  # error bars >= 0
    hi = [max(0.0, per_controller[n]["wilson95"][1] - r) for n, r in zip(names, rates)]
    ax.bar(names, rates, color=[colours[n] for n in names], yerr=[lo, hi], capsize=8)
    for i, n in enumerate(names):
        ax.text(i, 0.03, f"{per_controller[n]['passed']}/{per_controller[n]['runs']}", ha="center", fontsize=9)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (Wilson 95 % interval)")
    ax.set_title(f"reached within {budget_mm:g} mm, clearance >= probe radius, no bound violation", fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    save_figure(fig, path)
