"""Entry-point search (planner.entry, `plan --entry-span/--entry-step`): entries on the brain
outline at the entry's depth, headed along the inward normal, one eq. 10 selection over all."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from planner.bundled import DEFAULT_PROBE
from planner.entry import MAX_ENTRY_CANDIDATES, brain_outline, entry_poses, plan_entries
from planner.errors import InputError
from planner.planfile import plan_record, read_plan
from planner.probe import load_probe
from planner.riskmap import AVOID, RiskMap
from planner.workspace import Workspace
from tests.conftest import ROOT, assert_one_line_error

DEFAULT = ROOT / "data" / "scenarios" / "default.toml"
CENTRE, RADIUS = (100.0, 100.0), 60.0  # the synthetic brain: a disk of non-Avoid [mm]
HOLE, HOLE_RADIUS = (75.0, 100.0), 8.0  # an Avoid "ventricle" inside it


def disk_workspace(avoid_border=True) -> Workspace:
    rows = cols = 200
    r, c = np.mgrid[0:rows, 0:cols]
    x, y = c + 0.5, rows - r - 0.5  # pixel centres in the world frame (1 mm pixels)
    levels = np.full((rows, cols), AVOID if avoid_border else 0, np.uint8)
    levels[np.hypot(x - CENTRE[0], y - CENTRE[1]) < RADIUS] = 0
    levels[np.hypot(x - HOLE[0], y - HOLE[1]) < HOLE_RADIUS] = AVOID
    return Workspace(RiskMap(levels=levels), load_probe(DEFAULT_PROBE))


@pytest.fixture(scope="module")
def disk():
    return disk_workspace()


def polar(x, y):
    return math.hypot(x - CENTRE[0], y - CENTRE[1]), math.atan2(y - CENTRE[1], x - CENTRE[0])


def test_entries_lie_on_the_circle_at_the_entry_depth_spaced_by_step_along_the_outline(disk):
    rho, phi = 54.0, 0.3  # about 5.5 mm deep, like the bundled default's entry
    start = (CENTRE[0] + rho * math.cos(phi), CENTRE[1] + rho * math.sin(phi), 0.0, 0.0)
    poses = entry_poses(disk, start, span_mm=20.0, step_mm=2.0)
    assert len(poses) == 21
    assert poses[10][:2] == start[:2]  # the entry itself is the entry at arc length 0
    outline = brain_outline(disk, *start[:2])
    radius_outline = np.mean(np.hypot(outline.points[:, 0] - CENTRE[0], outline.points[:, 1] - CENTRE[1]))
    assert radius_outline > RADIUS - 1.5  # the OUTER boundary, not the ventricle's
    assert outline.length_mm == pytest.approx(2 * math.pi * radius_outline, rel=1e-3)
    radii, angles = zip(*(polar(x, y) for x, y, _ in poses))
    # R - depth, the depth being the entry's (the digital disk's pixel staircase, smoothed, leaves
    # < 0.1 mm of radius and < 1 degree of normal)
    np.testing.assert_allclose(radii, rho, atol=0.1)
    # each entry's foot on the outline (moved back out along its heading, the inward normal, by
    # the entry's depth) is 2 mm further along the outline than the previous one's
    depth = outline.nearest(*start[:2])[1]
    assert depth == pytest.approx(radius_outline - rho, abs=0.1)
    feet = [polar(x - depth * math.cos(t), y - depth * math.sin(t)) for x, y, t in poses]
    np.testing.assert_allclose([r for r, _ in feet], radius_outline, atol=0.1)
    arcs = np.unwrap([a for _, a in feet]) * radius_outline  # counter-clockwise
    np.testing.assert_allclose(arcs - arcs[10], np.arange(-10, 11) * 2.0, atol=0.1)
    np.testing.assert_allclose(np.diff(arcs), 2.0, atol=0.1)
    for x, y, theta in poses:  # headed along the inward normal, at the centre
        to_centre = math.atan2(CENTRE[1] - y, CENTRE[0] - x)
        assert abs(math.remainder(theta - to_centre, 2 * math.pi)) < math.radians(1)


def test_entry_headings_fan_each_point_around_the_normal(disk):
    start = (CENTRE[0], CENTRE[1] + 50.0, -1.0, 0.0)
    plain = entry_poses(disk, start, 4.0, 2.0)
    fanned = entry_poses(disk, start, 4.0, 2.0, headings=(-0.2, 0.0, 0.2))
    assert len(fanned) == 3 * len(plain) == 15
    for i, (x, y, theta) in enumerate(plain):
        for j, offset in enumerate((-0.2, 0.0, 0.2)):
            assert fanned[3 * i + j] == pytest.approx((x, y, theta + offset))


def test_one_selection_over_every_entry_and_invalid_entries_reported_not_raised(disk):
    query = disk.query(start=(CENTRE[0], CENTRE[1] + 50.0, -math.pi / 2, 0.0), target=(110.0, 75.0, 0.0),
                       thetas=tuple(np.linspace(-2.0, -1.1, 7)), method="cubic")
    poses = entry_poses(disk, query.start, 10.0, 5.0)
    poses.append((CENTRE[0] + 59.0, CENTRE[1], math.pi))  # 1 mm from Avoid
    poses.append((250.0, 10.0, 0.0))  # off the map
    found = plan_entries(disk, query, poses)
    assert len(found.entries) == 7 and found.selected is not None
    assert [e.feasible for e in found.entries[-2:]] == [False, False]
    assert "too close to Avoid" in found.entries[-2].reason and "outside the map" in found.entries[-1].reason
    feasible_costs = [c.cost for r in found.results if r is not None for c in r.candidates if c.cost is not None]
    best = found.result.selected_candidate.cost
    assert best == min(feasible_costs) == min(e.best_cost for e in found.entries if e.feasible)
    assert found.result.query.start[:3] == poses[found.selected]
    record = plan_record(found.result, disk.riskmap, disk.probe, "disk", found)
    assert [record["start"][k] for k in ("x", "y", "theta")] == list(poses[found.selected])
    assert len(record["entries"]) == 7 and record["selected_entry"] == found.selected
    assert "entries" not in plan_record(found.result, disk.riskmap, disk.probe, "disk")  # sting-plan/1 as before


def test_entries_outside_every_brain_outline_are_refused(disk):
    with pytest.raises(InputError, match="in Avoid"):
        brain_outline(disk, *HOLE)
    with pytest.raises(InputError, match="in Avoid"):
        brain_outline(disk, 5.0, 5.0)
    with pytest.raises(InputError, match="not enclosed by Avoid"):
        brain_outline(disk_workspace(avoid_border=False), 100.0, 150.0)


def test_more_candidates_than_the_limit_are_refused_before_planning(disk):
    query = disk.query(start=(CENTRE[0], CENTRE[1] + 50.0, -math.pi / 2, 0.0), target=(110.0, 75.0, 0.0))
    poses = [query.start[:3]] * (MAX_ENTRY_CANDIDATES // len(query.thetas) + 1)
    with pytest.raises(InputError, match=f"the limit is {MAX_ENTRY_CANDIDATES}"):
        plan_entries(disk, query, poses)


@pytest.fixture(scope="module")
def default_entry_plan(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("entries")
    proc = run_cli("plan", "--scenario", DEFAULT, "--entry-span", "4", "--entry-step", "2",
                   "--theta-range=-1.75:-1.55:5", "--out", out)
    return proc, out


def test_default_entry_search_writes_every_entry_and_starts_at_the_selected_one(default_entry_plan):
    proc, out = default_entry_plan
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((out / "plan.json").read_text())
    entries = plan["entries"]
    assert len(entries) == 5 and all(set(e) >= {"x", "y", "theta", "feasible", "best_cost"} for e in entries)
    assert (entries[2]["x"], entries[2]["y"]) == (110.0, 168.0)  # the scenario's entry, arc length 0
    chosen = entries[plan["selected_entry"]]
    assert [plan["start"][k] for k in ("x", "y", "theta")] == [chosen["x"], chosen["y"], chosen["theta"]]
    assert plan["start"]["kappa"] == 0.0  # the scenario's start curvature
    cost = plan["candidates"][plan["selected"]]["cost"]
    assert cost == chosen["best_cost"] == min(e["best_cost"] for e in entries if e["feasible"])
    assert all(e["best_cost"] is None for e in entries if not e["feasible"])
    loaded = read_plan(out / "plan.json")  # what simulate reads: the path leaves the selected entry
    assert loaded.path.sample(1.0).x[0] == pytest.approx(chosen["x"], abs=1e-9)
    assert (out / "plan.png").stat().st_size > 20_000


def run_in_process(*argv):
    """`sting-sim ARGV` in this process (bad input fails before any figure: fast), as a
    CompletedProcess-like object for assert_one_line_error."""
    import contextlib
    import io

    from sting_sim.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
    return SimpleNamespace(returncode=code, stdout="", stderr=err.getvalue())


@pytest.mark.parametrize("extra, words", [
    (["--entry-span", "0", "--entry-step", "1"], "positive finite"),
    (["--entry-span=-3", "--entry-step", "1"], "positive finite"),
    (["--entry-span", "nan", "--entry-step", "1"], "NaN"),
    (["--entry-span", "inf", "--entry-step", "1"], "infinite"),
    (["--entry-span", "4", "--entry-step", "0"], "positive finite"),
    (["--entry-span", "4", "--entry-step", "x"], "not a number"),
    (["--entry-span", "300", "--entry-step", "1"], "longer than half the brain outline"),
    (["--entry-span", "2", "--entry-step", "3"], "larger than the entry span"),
    (["--entry-span", "4"], "both --entry-span and --entry-step"),
    (["--entry-headings=-0.2:0.2:3"], "needs --entry-span"),
    (["--entry-span", "4", "--entry-step", "2", "--entry-headings", "1:2"], "A:B:N"),
    (["--entry-span", "4", "--entry-step", "2", "--entry-headings=-0.2:0.2:x"], "integer"),
    (["--entry-span", "4", "--entry-step", "2", "--entry-headings=0.2:-0.2:3"], "reversed"),
    (["--entry-span", "4", "--entry-step", "2", "--entry-headings=-2:2:5"], "within"),
    (["--entry-span", "30", "--entry-step", "0.1", "--entry-headings=-0.5:0.5:10"], "the limit is 200000"),
    (["--entry-span", "4", "--entry-step", "2", "--start=100,150,-1.5,0"], "inside an obstacle"),
    (["--entry-span", "5", "--entry-step", "1e-9"], "the limit is 200000 candidates"),
    (["--entry-span", "4", "--entry-step", "2", "--entry-headings=-0.1:0.1:100000000"], "beyond the limit of 10000"),
])
def test_bad_entry_search_input_one_line_exit_2_and_no_files(tmp_path, extra, words):
    out = tmp_path / "out"
    proc = run_in_process("plan", "--scenario", DEFAULT, "--out", out, *extra)
    assert_one_line_error(proc, words)
    assert not out.exists()


@pytest.mark.parametrize("n, sigma", [(2400, 20.0), (300, 20.0), (50, 20.0), (1000, 7.3)])
def test_outline_smoothing_is_scipys_periodic_gaussian_to_the_last_bit(n, sigma):
    from scipy.ndimage import gaussian_filter1d

    from planner.entry import periodic_gaussian

    values = 100 + 3 * np.cumsum(np.random.default_rng(n).normal(size=n))
    assert np.array_equal(periodic_gaussian(values, sigma), gaussian_filter1d(values, sigma, mode="wrap"))
