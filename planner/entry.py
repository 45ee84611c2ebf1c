"""Entry-point search: candidate burr-hole poses along the brain outline, each planned with the
query's fan, one path selected over all of them (paper eq. 10). World frame of `planner.frame`
(mm, rad, 1/mm).

    ws = Workspace.from_scenario("default")
    query = ws.query()
    poses = entry_poses(ws, query.start, span_mm=30.0, step_mm=1.0)
    found = plan_entries(ws, query, poses)   # found.result: the selected entry's PlanResult

The brain outline is the OUTER boundary of the connected component of non-Avoid pixels that
contains the entry (holes such as the ventricles are ignored): the component, morphologically
closed with a disk of OUTLINE_CLOSING_MM so that narrow Avoid slits reaching in from outside are
bridged (on the MNI slice the interhemispheric fissure, 4-12 mm wide and 45 mm deep, whose wall
is otherwise the nearest outline to the default entry and would head it sideways), then its
contour through boundary pixel centres, smoothed along itself (periodic Gaussian,
OUTLINE_SMOOTHING_MM) so that its normals are stable, and resampled by arc length (increasing
counter-clockwise). Arc length 0 is the outline point nearest the entry; the entry's distance to
it is its depth. Candidate entries lie every step along the outline within +-span, moved inward
along the outline's inward normal by that depth, so that the scenario's entry is itself the
candidate at arc length 0. Candidates that land in or near Avoid (under a bridged slit) are
infeasible entries.
"""

import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from planner.cspace import disk_kernel
from planner.errors import InputError
from planner.limits import MAX_BATCH_CANDIDATES
from planner.evaluation import select
from planner.fan import PlanQuery, PlanResult
from planner.names import FEASIBLE
from planner.workspace import Workspace, plan_many

# Gaussian sigma along the contour: on a digitised disk of radius 60 px the pixel staircase leaves
# normals within 0.8 degrees at 5 mm (1.6 at 3 mm); a burr hole is itself ~10-14 mm across.
OUTLINE_SMOOTHING_MM = 5.0
OUTLINE_CLOSING_MM = 8.0  # Avoid slits narrower than twice this (the fissure, sulci) are bridged
OUTLINE_SPACING_MM = 0.05  # arc-length resampling of the smoothed outline
MAX_ENTRY_CANDIDATES = MAX_BATCH_CANDIDATES  # entry poses x arrival headings x arrival curvatures, in all
MAX_HEADING_OFFSET = math.pi / 2  # rad from the inward normal; beyond it a heading points outwards


@dataclass(frozen=True)
class Outline:
    """A closed brain outline resampled by arc length: `points` (n, 2) world mm at arc lengths
    `s` = 0, h, 2h, ... (absolute, from an arbitrary contour start, increasing counter-clockwise),
    unit inward `normals` (n, 2), total `length_mm`."""

    points: np.ndarray
    normals: np.ndarray
    s: np.ndarray
    length_mm: float

    def at(self, s_mm) -> tuple[np.ndarray, np.ndarray]:
        """(points, unit inward normals), each (k, 2), at absolute arc lengths `s_mm` (periodic)."""
        s_mm = np.asarray(s_mm, float) % self.length_mm
        grid = np.append(self.s, self.length_mm)

        def interp(values):
            return np.interp(s_mm, grid, np.append(values, values[0]))

        p = np.column_stack([interp(self.points[:, 0]), interp(self.points[:, 1])])
        n = np.column_stack([interp(self.normals[:, 0]), interp(self.normals[:, 1])])
        return p, n / np.linalg.norm(n, axis=1, keepdims=True)

    def nearest(self, x: float, y: float) -> tuple[float, float]:
        """(absolute arc length, distance [mm]) of the outline point nearest world point (x, y)."""
        d = np.hypot(self.points[:, 0] - x, self.points[:, 1] - y)
        i = int(np.argmin(d))
        return float(self.s[i]), float(d[i])


def brain_outline(ws: Workspace, x: float, y: float, closing_mm: float = OUTLINE_CLOSING_MM) -> Outline:
    """The outer boundary of the non-Avoid component containing world point (x, y), smoothed and
    resampled by arc length. InputError when the point is off the map or in Avoid, or when its
    component is not enclosed by Avoid (it reaches the map edge, or the map has no Avoid)."""
    riskmap, grid = ws.riskmap, ws.riskmap.grid
    if not grid.contains(x, y):
        raise InputError(f"entry ({x:g}, {y:g}) mm is outside the map, so outside every brain outline")
    row, col = grid.pixel_index(x, y)
    avoid = riskmap.avoid
    if avoid[row, col]:
        raise InputError(f"entry ({x:g}, {y:g}) mm is in Avoid, outside every brain outline")
    _, labels = cv2.connectedComponents((~avoid).astype(np.uint8), connectivity=4)  # non-Avoid components
    region = labels == labels[row, col]
    if region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any() or not avoid.any():
        raise InputError(f"entry ({x:g}, {y:g}) mm is outside every brain outline: its non-Avoid region "
                         "is not enclosed by Avoid (it reaches the map edge)")
    h = grid.mm_per_px
    pad = int(math.ceil(closing_mm / h)) + 1
    mask = np.pad(region, pad).astype(np.uint8)
    if closing_mm > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, disk_kernel(closing_mm / h))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(contours, key=len)[:, 0, :] - pad  # (col, row) of boundary pixels, outer boundary only
    px, py = grid.pixel_centre(contour[:, 1], contour[:, 0])
    if len(contour) < 8 or region.sum() * h * h < 4 * math.pi * OUTLINE_SMOOTHING_MM ** 2:
        raise InputError(f"entry ({x:g}, {y:g}) mm lies in a non-Avoid region too small to be a brain outline")
    # Uniform in arc length, smoothed periodically, then resampled finely by its own arc length.
    coarse = _resample_closed(np.column_stack([px, py]), 0.25 * h)
    sigma = OUTLINE_SMOOTHING_MM / (0.25 * h)
    smooth = np.column_stack([periodic_gaussian(coarse[:, k], sigma) for k in (0, 1)])
    points = _resample_closed(smooth, OUTLINE_SPACING_MM)
    area = 0.5 * np.sum(points[:, 0] * np.roll(points[:, 1], -1) - np.roll(points[:, 0], -1) * points[:, 1])
    if area < 0:
        points = points[::-1].copy()  # counter-clockwise, so that the interior is on the left
    length = float(np.sum(np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)))
    tangent = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normals = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    s = np.arange(len(points)) * (length / len(points))
    return Outline(points, normals, s, length)


def periodic_gaussian(values: np.ndarray, sigma: float) -> np.ndarray:
    """`values` of a closed curve (1-D, periodic) smoothed by a Gaussian of std `sigma` samples,
    truncated at 4 sigma: scipy.ndimage.gaussian_filter1d(values, sigma, mode="wrap") to the last
    bit (its kernel, and its sum from the outermost pair of neighbours inwards; a test checks it),
    without importing scipy.ndimage (0.2 s of the command line's start-up)."""
    radius = int(4.0 * float(sigma) + 0.5)
    k = np.arange(-radius, radius + 1)
    kernel = np.exp(-0.5 / (sigma * sigma) * k**2)
    kernel = kernel / kernel.sum()
    i = np.arange(len(values))
    out = values * kernel[radius]
    for j in range(radius, 0, -1):
        out += (values.take(i - j, mode="wrap") + values.take(i + j, mode="wrap")) * kernel[radius - j]
    return out


def _resample_closed(points: np.ndarray, spacing: float) -> np.ndarray:
    """A closed polyline resampled at (about) `spacing` in arc length, starting at points[0]."""
    closed = np.vstack([points, points[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    keep = np.append(True, seg > 0)  # drop repeated points
    closed = closed[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    n = max(int(round(s[-1] / spacing)), 8)
    t = np.arange(n) * (s[-1] / n)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def entry_poses(ws: Workspace, start, span_mm: float, step_mm: float, headings=None) -> list:
    """Candidate entry poses (x, y, theta) along the brain outline through `start` (x, y, ...):
    arc lengths k * step within +-span of the start's nearest outline point, each moved inward
    by the start's depth; theta is the inward normal, or with `headings` (rad, relative to the
    normal) one pose per heading, grouped by point. The pose at arc length 0 is the start's
    position exactly. InputError for a bad span, step or heading, or a start outside every
    brain outline."""
    span, step = _positive(span_mm, "entry span"), _positive(step_mm, "entry step")
    if step > span:
        raise InputError(f"the entry step {step:g} mm is larger than the entry span {span:g} mm")
    offsets = (0.0,) if headings is None else tuple(float(a) for a in headings)
    if not offsets or not all(math.isfinite(a) and abs(a) < MAX_HEADING_OFFSET for a in offsets):
        raise InputError(f"entry headings must be finite and within +-{MAX_HEADING_OFFSET:.4f} rad "
                         f"of the inward normal, got {offsets}")
    x0, y0 = float(start[0]), float(start[1])
    outline = brain_outline(ws, x0, y0)
    if span > outline.length_mm / 2:
        raise InputError(f"the entry span {span:g} mm is longer than half the brain outline "
                         f"({outline.length_mm / 2:.1f} mm)")
    s0, depth = outline.nearest(x0, y0)
    n = int(math.floor(span / step + 1e-9))
    count = (2 * n + 1) * len(offsets)  # every pose is at least one candidate: refuse before allocating
    if count > MAX_ENTRY_CANDIDATES:
        raise InputError(f"the entry search has {count} entry poses (span {span:g} mm, step {step:g} mm, "
                         f"{len(offsets)} headings); the limit is {MAX_ENTRY_CANDIDATES} candidates")
    arcs = np.arange(-n, n + 1) * step
    points, normals = outline.at(s0 + arcs)
    xy = points + depth * normals
    xy[n] = (x0, y0)  # arc length 0: the start itself (the construction meets it to the resampling)
    normal_theta = np.arctan2(normals[:, 1], normals[:, 0])
    return [(float(px), float(py), float(th + a)) for (px, py), th in zip(xy, normal_theta) for a in offsets]


def _positive(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"the {what} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise InputError(f"the {what} must be a positive finite length in mm, got {value!r}")
    return v


@dataclass(frozen=True)
class Entry:
    """One entry pose and what planning from it gave: `best_cost` is the lowest eq. 10 cost of
    its candidates (normalised over every entry's candidates, see plan_entries), None when it
    has no feasible candidate; `reason` says why it is infeasible ('' when feasible)."""

    x: float
    y: float
    theta: float
    feasible: bool
    best_cost: float | None
    reason: str = ""


@dataclass(frozen=True)
class EntryResult:
    """Every entry, each valid entry's PlanResult (None for an invalid entry; costs set by the
    one selection over all entries), the selected entry's index (None when nothing is
    feasible) and timings [s]."""

    query: PlanQuery
    entries: tuple[Entry, ...]
    results: tuple[PlanResult | None, ...]
    selected: int | None
    timings_s: dict = field(default_factory=dict)

    @property
    def result(self) -> PlanResult:
        """The selected entry's PlanResult; with nothing feasible, an empty result at the query's
        own start."""
        if self.selected is None:
            return PlanResult(self.query, [], None, dict(self.timings_s))
        return self.results[self.selected]

    def failure_summary(self) -> str:
        """Why nothing is feasible, counted over every candidate of every entry."""
        planned = [c for r in self.results if r is not None for c in r.candidates]
        invalid = sum(r is None for r in self.results)
        text = PlanResult(self.query, planned, None).failure_summary() if planned else "no feasible candidate"
        return f"{text} (over {len(self.entries)} entries, {invalid} of them invalid poses)"


def plan_entries(ws: Workspace, query: PlanQuery, poses) -> EntryResult:
    """Plan `query` (its target, fan, limits, weights and start curvature) from each entry pose
    (x, y, theta) and select one path over all of them.

    Selection: one eq. 10 over every feasible candidate of every entry (planner.evaluation.select on the
    concatenated candidates). Eq. 10 divides length, clearance and risk by their maxima over the
    set it ranks, so costs are comparable only within one set: a per-entry selection would rank
    each entry's paths only against its own fan, and its costs would mean different things at
    different entries (an entry with a single feasible path always scores alpha + gamma, however
    long or risky that path is). Ranking all candidates together makes the chosen path the eq. 10 best of the whole
    search, as if all entries' candidates were one fan; each entry's best_cost is then its lowest
    cost on that common scale, and the selected path's cost is the minimum over all entries.

    Poses that are off the map or too close to Avoid are infeasible entries, not errors;
    InputError for a bad query, no pose, or more than MAX_ENTRY_CANDIDATES candidates in all."""
    t0 = time.perf_counter()
    query = ws.validate(query)
    try:
        poses = [tuple(float(v) for v in p) for p in poses]
    except (TypeError, ValueError):
        poses = []
    if not poses or any(len(p) != 3 or not all(math.isfinite(v) for v in p) for p in poses):
        raise InputError("entry search needs at least one entry pose of three finite numbers (x, y, theta)")
    fan_size = len(query.thetas) * len(query.arrival_kappas or (0,))
    total = len(poses) * fan_size
    if total > MAX_ENTRY_CANDIDATES:
        raise InputError(f"the entry search has {len(poses)} entry poses x {fan_size} arrival headings = "
                         f"{total} candidates; the limit is {MAX_ENTRY_CANDIDATES}")
    queries, reasons = {}, {}
    for i, (x, y, theta) in enumerate(poses):
        q = replace(query, start=(x, y, theta, query.start[3]))
        try:
            queries[i] = ws.validate(q)
        except InputError as exc:  # only the start changed: this pose is off the map or too close to Avoid
            reasons[i] = str(exc).replace("start", "entry pose", 1)
    timings = {"validate_entries": time.perf_counter() - t0}

    t0 = time.perf_counter()
    planned = dict(zip(queries, plan_many(list(queries.values()), ws)))
    timings["plan_many"] = time.perf_counter() - t0
    for r in list(planned.values())[:1]:  # plan_many plans all fans together: one set of stage times
        timings.update({f"fans_{key}": v for key, v in r.timings_s.items()})

    t0 = time.perf_counter()
    order = list(planned)
    flat = [c for i in order for c in planned[i].candidates]
    owner = [i for i in order for _ in planned[i].candidates]
    costed, best = select(flat, query.weights)
    results, entries, k = [None] * len(poses), [], 0
    for i in order:
        n = len(planned[i].candidates)
        cands = costed[k : k + n]
        feasible = [j for j, c in enumerate(cands) if c.status == FEASIBLE]
        local = min(feasible, key=lambda j: cands[j].cost) if feasible else None  # first on ties, as select
        results[i] = replace(planned[i], candidates=cands, selected=local)
        k += n
    for i, (x, y, theta) in enumerate(poses):
        r = results[i]
        cost = None if r is None or r.selected is None else r.candidates[r.selected].cost
        reason = reasons.get(i) or ("" if cost is not None else r.failure_summary())
        entries.append(Entry(x, y, theta, cost is not None, cost, reason))
    timings["selection"] = time.perf_counter() - t0
    selected = None if best is None else owner[best]
    return EntryResult(query, tuple(entries), tuple(results), selected, timings)
