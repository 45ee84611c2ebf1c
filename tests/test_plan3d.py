"""The 3-D planner on the bundled MNI152 risk volume (planner.fan3d, planner.workspace3d): what it
selects is checked independently of how it was found, and bad queries are refused."""

import json
import math

import numpy as np
import pytest

from planner import InputError, Workspace3D, plan
from planner.batch_optimize3d import BatchProblem3D, _Residuals3D
from planner.bundled import MNI_RISK_VOLUME
from planner.fan3d import cone_directions
from planner.names import FEASIBLE
from planner.path3d import frame_from_tangent
from planner.planfile3d import plan3d_record, read_plan3d
from planner.spiral3d import solve_cubic3d_arrays


@pytest.fixture(scope="module")
def ws():
    return Workspace3D.from_scenario("default3d")


@pytest.fixture(scope="module")
def result(ws):
    return plan(ws.query(), ws)


def test_default3d_is_solved_through_the_obstacle_cost_only_where_its_straight_line_is_blocked(ws, result):
    q = result.query
    line = np.linspace(q.start_p, q.target_p, 2000)
    assert ws.field.distance_at(line).min() < q.clearance_mm  # no straight needle is safe
    assert len(q.directions) >= 100
    rescued = [c for c in result.candidates if c.status == FEASIBLE and c.stage != "cubic"]
    assert len(rescued) >= 10
    cubic_only = plan(ws.query(method="cubic"), ws)
    feasible = sum(c.status == FEASIBLE for c in result.candidates)
    assert sum(c.status == FEASIBLE for c in cubic_only.candidates) == feasible - len(rescued)
    assert result.selected is not None


def test_the_selected_path_keeps_its_clearance_bounds_and_end_point_when_resampled_densely(ws, result):
    q, chosen = result.query, result.selected_candidate
    smp = chosen.path.sample(0.05)
    clearance = ws.field.distance_at(smp.p).min()
    assert clearance >= q.clearance_mm
    assert clearance == pytest.approx(chosen.min_clearance_mm, abs=0.05)
    kappa = np.hypot(smp.kappa1, smp.kappa2)
    assert kappa.max() <= q.kappa_max and kappa.max() <= chosen.max_abs_kappa + 1e-12
    dkappa = np.hypot(np.gradient(smp.kappa1, smp.s), np.gradient(smp.kappa2, smp.s))
    assert dkappa.max() <= q.dkappa_max * (1 + 1e-3)
    assert np.linalg.norm(smp.p[-1] - q.target_p) <= 1e-6
    assert np.linalg.norm(smp.T[-1] - np.array(chosen.direction)) <= 1e-9  # arrives along its direction
    assert smp.T[0] @ np.array(q.start_R)[:, 0] == pytest.approx(1.0, abs=1e-12)  # leaves along the insertion direction


def test_cone_directions_are_unit_inside_the_cone_and_start_on_its_axis():
    axis = np.array([0.2, -0.5, 0.8])
    d = cone_directions(axis, math.radians(20), 150)
    unit_axis = axis / np.linalg.norm(axis)
    angles = np.degrees(np.arccos(np.clip(d @ unit_axis, -1, 1)))
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert angles[0] == pytest.approx(0.0, abs=1e-6) and angles[-1] == pytest.approx(20.0)
    assert angles.max() <= 20.0 + 1e-9
    assert len(np.unique(d.round(9), axis=0)) == 150


def test_the_3d_residual_jacobians_match_central_differences(ws):
    e, t = np.array([13.0, -55.0, 71.0]), np.array([28.0, -8.0, 2.0])
    chord = (t - e) / np.linalg.norm(t - e)
    B, order = 3, 6
    rng = np.random.default_rng(2)
    goal_T = chord + rng.normal(0, 0.15, (B, 3))
    goal_T /= np.linalg.norm(goal_T, axis=1)[:, None]
    start = (np.tile(e, (B, 1)), np.tile(frame_from_tangent(chord), (B, 1, 1)), np.zeros((B, 2)))
    goal = (np.tile(t, (B, 1)), goal_T, np.zeros((B, 2)))
    cubic = solve_cubic3d_arrays(*start, *goal)
    for kappa_max, dkappa_max in ((0.0065, 0.001), (1e-4, 1e-6)):  # loose, and every hinge active
        problem = BatchProblem3D(*start, *goal, kappa_max, dkappa_max, ws.field, margin_mm=3.0)
        model = _Residuals3D(problem, order, 60)
        init = np.zeros((B, 2, order + 1))
        init[:, 0, :4], init[:, 1, :4] = cubic.coeffs1, cubic.coeffs2
        k = np.arange(4, order + 1)
        init[:, :, 4:] = rng.normal(0, 1.0, (B, 2, order - 3)) * 1e-3 / 90.0**k  # |kappa| change ~1e-3 /mm
        z = model.to_z(init, cubic.length * 1.02, np.arange(B))
        rows = np.arange(B)
        state = model.evaluate(z, rows)
        numeric_J, numeric_A = np.zeros_like(state.J), np.zeros_like(state.A)
        for k in range(z.shape[1]):
            dz = np.zeros_like(z)
            dz[:, k] = 1e-6
            up, down = model.evaluate(z + dz, rows), model.evaluate(z - dz, rows)
            numeric_J[..., k], numeric_A[..., k] = (up.r - down.r) / 2e-6, (up.h - down.h) / 2e-6
        assert (state.r > 0).sum() > 20
        assert np.abs(numeric_J - state.J).max() <= 1e-6 * np.abs(numeric_J).max()
        assert np.abs(numeric_A - state.A).max() <= 1e-6 * np.abs(numeric_A).max()


def test_plan3d_json_records_the_selected_path_and_reads_back(ws, result, tmp_path):
    record = plan3d_record(result, ws.volume, ws.probe, ws.name)
    file = tmp_path / "plan3d.json"
    file.write_text(json.dumps(record))
    loaded = read_plan3d(file)
    chosen = result.selected_candidate
    assert record["schema"] == "sting-plan3d/1" and record["selected"] == result.selected
    assert np.allclose(loaded.path.end_state()[0], result.query.target_p, atol=1e-6)
    assert np.max(np.diff(record["path"]["s"])) <= 0.5
    assert loaded.path.length == chosen.length and len(record["candidates"]) == len(result.candidates)
    assert np.array(record["volume"]["affine"]).shape == (4, 4)
    record["selected"] = next(i for i, c in enumerate(result.candidates) if c.status != FEASIBLE)
    file.write_text(json.dumps(record))
    with pytest.raises(InputError, match="not feasible"):
        read_plan3d(file)
    file.write_text("{")
    with pytest.raises(InputError):
        read_plan3d(file)


@pytest.mark.parametrize("changes, message", [
    (dict(target_p=(500.0, 0.0, 0.0)), "outside the volume"),
    (dict(target_p=(15.0, -5.0, 20.0)), "too close to Avoid"),
    (dict(start_direction=(0.0, 0.0, 0.0)), "no direction"),
    (dict(cone_deg=0.0), "cone half-angle"),
    (dict(cone_deg=float("nan")), "NaN"),
    (dict(count=0), "direction count"),
    (dict(count=10**6), "direction count"),
    (dict(start_R=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 2.0))), "orthonormal"),
    (dict(kappa_max=0.5), "exceeds the probe's limit"),
    (dict(start_kappa=(0.01, 0.0)), "exceeds kappa_max"),
    (dict(method="paper"), "unknown 3-D method"),
    (dict(weights=(1.0, 1.0, 1.0)), "sum to 1"),
    (dict(bogus=1), "unknown query field"),
])
def test_bad_3d_queries_are_refused_with_one_line(ws, changes, message):
    with pytest.raises(InputError, match=message) as info:
        ws.query(**changes)
    assert "\n" not in str(info.value)


def test_a_target_in_a_ventricle_is_named_inside_avoid(ws):
    avoid = np.argwhere(ws.volume.avoid & (ws.field.distance_mm == 0))
    centre = np.array(ws.volume.grid.shape) / 2
    inner = avoid[np.argmin(np.linalg.norm(avoid - centre, axis=1))]  # a ventricle voxel near the middle
    with pytest.raises(InputError, match="inside an obstacle"):
        ws.query(target_p=tuple(ws.volume.grid.voxel_to_world(inner[None])[0]))


def test_the_plan3d_command_writes_its_three_files_and_exits_by_outcome(tmp_path, capsys):
    from sting_sim.cli import main

    assert main(["plan3d", "--scenario", "default3d", "--out", str(tmp_path / "ok")]) == 0
    record = json.loads((tmp_path / "ok" / "plan3d.json").read_text())
    end = np.array(record["path"]["p"][-1])
    assert np.linalg.norm(end - np.array(record["target"]["p"])) <= 1e-6
    assert (tmp_path / "ok" / "plan3d.png").stat().st_size > 50_000
    assert (tmp_path / "ok" / "plan3d.html").stat().st_size > 1_000_000
    assert "feasible only through the obstacle cost" in capsys.readouterr().out
    ad_hoc = ["plan3d", "--volume", str(MNI_RISK_VOLUME), "--start", "13,-55,71,0.30,0.54,-0.79",
              "--count", "5", "--out", str(tmp_path / "bad")]
    assert main(ad_hoc + ["--target", "15,-5,20"]) == 2  # too close to Avoid
    err = capsys.readouterr().err
    assert "too close to Avoid" in err and err.count("\n") == 1
    assert main(ad_hoc + ["--target", "28,-8,2", "--kappa-max", "0.001"]) == 3  # nothing that tight is feasible
    assert json.loads((tmp_path / "bad" / "plan3d.json").read_text())["selected"] is None


def test_an_insertion_direction_pointing_away_from_the_target_fails_quickly(ws):
    """Pointing out of the brain, no cubic converges; the Newton rows that only crawl (steps
    below 2^-10) must be dropped rather than integrated for ~140 s."""
    away = -np.array(ws.query().start_R)[:, 0]
    result = plan(ws.query(start_direction=tuple(away), method="cubic"), ws)
    assert result.selected is None
    assert result.timings_s["cubic_fan"] < 20.0


@pytest.mark.parametrize("option", ["--target", "--start-kappa", "--target-kappa", "--cone", "--count",
                                    "--kappa-max", "--weights"])
def test_an_empty_plan3d_option_is_refused_not_silently_ignored(tmp_path, capsys, option):
    from sting_sim.cli import main

    assert main(["plan3d", "--scenario", "default3d", f"{option}=", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sting-sim: error:") and option in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_a_far_off_target_is_named_outside_the_volume_and_a_huge_direction_is_still_a_direction(ws):
    with pytest.raises(InputError, match="target .* is outside the volume"):
        ws.query(target_p=(1e308, 0.0, 0.0))
    with pytest.raises(InputError, match="start .* is outside the volume"):
        ws.query(start_p=(-1e308, 0.0, 0.0))
    unit = np.array(ws.query().start_R)
    for scale in (1e307, 1e-300):
        scaled = ws.query(start_direction=tuple(scale * unit[:, 0]))
        assert np.allclose(np.array(scaled.start_R), unit, atol=1e-12)
