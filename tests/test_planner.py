"""The obstacle planner, the fan's feasibility labels and eq. 10 selection (paper III-B2, III-C)."""

import dataclasses

import numpy as np
import pytest

from planner.costs import PenetrationCost, gaussian_window, inverse_distance_cost, window_cost
from planner import InputError, ProbeModel, Workspace, plan, plan_many
from planner.cspace import build_clearance_field
from planner.evaluation import select
from planner.fan import evaluate
from planner.riskmap import AVOID, RiskMap
from tests.test_spiral import integrate_dop853

# A 120 x 120 mm map, Accessible with a band of Common rows, and an Avoid disk of radius 8 mm at
# (60, 60) lying on the straight line from the start to the target.
rows, cols = np.mgrid[0:120, 0:120]
LEVELS = np.zeros((120, 120), np.uint8)
LEVELS[(rows >= 20) & (rows < 50)] = 51  # y in (70, 100] is Common: a risk term to trade
LEVELS[(cols + 0.5 - 60) ** 2 + (120 - rows - 0.5 - 60) ** 2 <= 64] = AVOID
DISK_MAP = RiskMap(levels=LEVELS)
# a probe that bends three times harder than STING: D_c = 2 + 2 = 4 mm
PROBE = ProbeModel(name="test", outer_diameter_mm=4.0, control_error_mm=2.0, kappa_max_per_mm=0.03,
                   dkappa_max_per_mm2=0.003, k_offset_per_mm2=0.003, offset_max_mm=10.0,
                   offset_rate_max_mm_s=2.0, speed_mm_s=1.0, gain_uncertainty=0.2)
WS = Workspace(DISK_MAP, PROBE)
FIELD = WS.field
QUERY = WS.query(start=(15.0, 58.0, 0.0, 0.0), target=(105.0, 62.0, 0.0),  # at the probe's limit, not its trackable bound
                 thetas=tuple(np.linspace(-0.6, 0.6, 25)), method="sting", max_order=6, kappa_max=PROBE.kappa_max_per_mm)


@pytest.fixture(scope="module")
def sting_plan():
    return plan(QUERY, WS)


def test_every_cubic_collides_with_the_disk_but_the_obstacle_cost_finds_feasible_paths(sting_plan):
    cubic = plan(dataclasses.replace(QUERY, method="cubic"), WS)
    assert all("collision" in c.violations for c in cubic.candidates)
    rescued = [c for c in sting_plan.candidates if c.status == "feasible"]
    assert len(rescued) >= 5 and all(c.stage == "penetration" and c.order >= 4 for c in rescued)


def test_feasible_candidates_meet_every_constraint_checked_independently(sting_plan):
    for c in sting_plan.candidates:
        if c.status != "feasible":
            continue
        end = integrate_dop853(c.path.start, c.path.coeffs, c.path.length)
        assert np.hypot(end[0] - 105.0, end[1] - 62.0) <= 1e-9
        assert abs(end[2] - c.theta_T) <= 1e-9 and abs(end[3]) <= 1e-12
        dense = c.path.sample(0.05)
        assert np.abs(dense.kappa).max() <= QUERY.kappa_max
        assert np.abs(dense.dkappa_ds).max() <= QUERY.dkappa_max
        true_clearance = np.hypot(dense.x - 60.0, dense.y - 60.0).min() - 7.5  # to the outer Avoid centres
        assert c.min_clearance_mm >= 4.0 and true_clearance >= 4.0 - 0.1


def test_status_labels_agree_with_the_metrics(sting_plan):
    for c in sting_plan.candidates:
        violations, metrics = evaluate(c.path, DISK_MAP, FIELD, QUERY)
        assert violations == c.violations
        assert (c.status == "feasible") == (not violations)
        assert ("curvature" in violations) == (metrics["max_abs_kappa"] > QUERY.kappa_max)


@pytest.mark.parametrize("weights, key, best", [
    ((1.0, 0.0, 0.0), "length", min),
    ((0.0, 1.0, 0.0), "min_clearance_mm", max),
    ((0.0, 0.0, 1.0), "risk", min),
])
def test_eq10_extreme_weights_pick_shortest_clearest_and_least_risky(sting_plan, weights, key, best):
    candidates, chosen = select(sting_plan.candidates, weights)
    feasible = [c for c in candidates if c.status == "feasible"]
    assert getattr(candidates[chosen], key) == best(getattr(c, key) for c in feasible)
    assert all(c.cost is None for c in candidates if c.status != "feasible")
    assert candidates[chosen].cost == min(c.cost for c in feasible)


def test_no_feasible_candidate_gives_no_selection_and_a_reason():
    tight = dataclasses.replace(QUERY, kappa_max=0.004, method="cubic")
    result = plan(tight, WS)
    assert result.selected is None
    assert "collision" in result.failure_summary() and "of 25" in result.failure_summary()


def test_the_papers_window_cost_is_flat_deep_inside_a_large_obstacle():
    levels = np.zeros((100, 100), np.uint8)
    levels[20:80, 20:80] = AVOID  # 60 mm block
    m = RiskMap(levels=levels)
    field_ = build_clearance_field(m, 4.0)
    l_new = window_cost(field_)
    pen = PenetrationCost(field_)
    x, y = np.array([45.0, 50.0]), np.array([50.0, 50.0])  # deep inside
    _, gx, gy = l_new.integrand(x, y)
    assert np.allclose([gx, gy], 0.0)  # no direction out: the paper's cost cannot escape
    _, px, _ = pen.integrand(x, y)
    assert px[0] > 0  # penetration cost still points out (towards x = 20 is downhill)
    f_far, _, _ = l_new.integrand(np.array([2.0]), np.array([98.0]))  # window reaches past the edge
    assert f_far[0] > 0  # near the map edge: the outside counts as obstacle


def test_window_is_a_normalised_gaussian_and_thompson_sums_components():
    g = gaussian_window(4, 2.0)
    assert g.shape == (9, 9) and g.sum() == pytest.approx(1.0) and g[4, 4] == g.max()
    levels = np.zeros((60, 60), np.uint8)
    levels[10, 10] = levels[50, 50] = AVOID
    m = RiskMap(levels=levels)
    tk = inverse_distance_cost(m.avoid, m.grid, lam=1.0)
    x, y = m.grid.pixel_centre(30, 30)
    d1 = np.hypot(x - 10.5, y - (60 - 10.5))
    d2 = np.hypot(x - 50.5, y - (60 - 50.5))
    assert tk.integrand(np.array([x]), np.array([y]))[0][0] == pytest.approx(1 / d1 + 1 / d2)


@pytest.mark.parametrize("which", ["penetration", "l_new"])
def test_path_cost_gradient_matches_central_differences(which):
    from planner.optimize import path_cost

    cost = PenetrationCost(FIELD) if which == "penetration" else window_cost(FIELD)
    start = (15.0, 58.0, 0.0)
    coeffs = np.array([0.0, 4e-4, -8e-6, 5e-8, -1e-10])
    S = 92.0
    value, grad = path_cost(start, coeffs, S, cost, 90)
    assert value > 0
    for i in range(len(coeffs)):  # p = [c_1 .. c_4, S]
        step = 1e-6 * (abs(coeffs[i + 1]) if i < 4 else S)
        up, down = coeffs.copy(), coeffs.copy()
        if i < 4:
            up[i + 1] += step
            down[i + 1] -= step
            fd = (path_cost(start, up, S, cost, 90)[0] - path_cost(start, down, S, cost, 90)[0]) / (2 * step)
        else:
            fd = (path_cost(start, coeffs, S + step, cost, 90)[0] - path_cost(start, coeffs, S - step, cost, 90)[0]) / (2 * step)
        assert grad[i] == pytest.approx(fd, rel=1e-3)


def test_arrival_curvatures_multiply_the_fan_and_each_candidate_arrives_with_its_own():
    query = dataclasses.replace(QUERY, thetas=tuple(np.linspace(-0.3, 0.3, 7)), arrival_kappas=(0.0, 0.004))
    result = plan(query, WS)
    assert len(result.candidates) == 14
    assert sorted({c.kappa_T for c in result.candidates}) == [0.0, 0.004]
    for c in result.candidates:
        if c.status == "feasible":
            end = integrate_dop853(c.path.start, c.path.coeffs, c.path.length)
            assert abs(end[3] - c.kappa_T) <= 1e-12 and abs(end[2] - c.theta_T) <= 1e-9
    assert any(c.status == "feasible" and c.kappa_T == 0.004 for c in result.candidates)


def test_the_front_door_plans_a_bundled_scenario_by_name():
    ws = Workspace.from_scenario("default")
    result = plan(ws.query(thetas=tuple(np.linspace(-1.75, -1.70, 3))), ws)
    assert ws.field.clearance_mm == ws.probe.clearance_mm == 4.0
    assert len(result.candidates) == 3 and result.query.clearance_mm == 4.0


@pytest.mark.parametrize("change, words", [
    (dict(method="magic"), "unknown method"),
    (dict(thetas=()), "heading range is empty"),
    (dict(thetas=(0.2, 0.1)), "reversed"),
    (dict(weights=(1, 1, 1)), "sum to 1"),
    (dict(weights=(0.5, 0.5)), "needs 3 numbers"),
    (dict(start=(15.0, 58.0, 0.0)), "needs 4 numbers"),
    (dict(start=(15.0, float("nan"), 0.0, 0.0)), "NaN"),
    (dict(target=("a", 62.0, 0.0)), "must hold numbers"),
    (dict(kappa_max=0.05), "exceeds the probe's limit 0.03"),
    (dict(dkappa_max=1.0), "exceeds the probe's limit 0.003"),
    (dict(max_order=12), "max_order"),
    (dict(thetas=tuple(np.linspace(-1, 1, 20_001))), "the limit is 10000"),
    (dict(target=(60.0, 60.0, 0.0)), "inside an obstacle"),
    (dict(start=(500.0, 58.0, 0.0, 0.0)), "outside the map"),
    (dict(thetas={0.1: 1}), "must be a sequence"),
    (dict(thetas={0.1, 0.2}), "must be a sequence"),
    (dict(thetas="0.1"), "must be a sequence"),
    (dict(thetas=np.array(["0.1"])), "must hold numbers"),
    (dict(thetas=(1e17,)), "within \\+-100 rad"),
    (dict(start=(15.0, 58.0, 1e300, 0.0)), "within \\+-100 rad"),
    (dict(start=(10**400, 58.0, 0.0, 0.0)), r"\(401 characters\) is not a finite number"),
    (dict(start=(105.0, 62.0, 0.0, 0.0)), "start and target are the same point"),
])
def test_plan_refuses_a_bad_query_with_input_error(change, words):
    with pytest.raises(InputError, match=words):
        plan(dataclasses.replace(QUERY, **change), WS)


def test_a_numpy_integer_max_order_is_an_integer():
    assert WS.validate(dataclasses.replace(QUERY, max_order=np.int64(5))).max_order == 5


@pytest.mark.parametrize("call, words", [
    (lambda: plan_many(None, WS), "plan_many needs a list of PlanQuery"),
    (lambda: plan_many(QUERY, WS), "got PlanQuery"),
    (lambda: plan_many(3, WS), "plan_many needs a list of PlanQuery"),
    (lambda: plan_many([dataclasses.replace(QUERY, thetas=tuple(np.linspace(-1, 1, 10_000)))] * 21, WS),
     "210000 candidates in all; the limit is 200000"),
    (lambda: Workspace.from_scenario(None), "the scenario must be a file path"),
    (lambda: Workspace.from_scenario(3), "the scenario must be a file path"),
    (lambda: Workspace.from_scenario("default", map_path=3), "map_path must be a file path"),
    (lambda: Workspace.from_scenario("default", probe_path=1.0), "probe_path must be a file path"),
    (lambda: Workspace.from_files(None), "map_path must be a file path"),
    (lambda: Workspace(DISK_MAP, PROBE, "default"), "scenario must be a Scenario"),
    (lambda: Workspace(DISK_MAP, dataclasses.replace(PROBE, control_error_mm=-50.0)), "control_error_mm must be a positive"),
    (lambda: Workspace(DISK_MAP, dataclasses.replace(PROBE, kappa_max_per_mm=float("nan"))), "kappa_max_per_mm must be"),
    (lambda: build_clearance_field(DISK_MAP, float("nan")), "clearance must be a positive finite number"),
    (lambda: build_clearance_field(DISK_MAP, -3.0), "clearance must be a positive finite number"),
    (lambda: WS.query(start="abcd", target=(105.0, 62.0, 0.0)), "must be a sequence of numbers"),
    (lambda: WS.query(start=(15.0,), target=(105.0, 62.0, 0.0)), "needs 4 numbers"),
    (lambda: WS.query(start=(None, 58.0, 0.0, 0.0), target=(105.0, 62.0, 0.0)), "must hold numbers"),
    (lambda: WS.query(start=(15.0, 58.0, 0.0, 0.0), target=5), "must be a sequence of numbers"),
])
def test_the_front_door_refuses_wrong_types_with_input_error(call, words):
    with pytest.raises(InputError, match=words):
        call()


def test_a_query_whose_clearance_differs_from_the_field_is_refused():
    wider = Workspace(DISK_MAP, dataclasses.replace(PROBE, control_error_mm=6.0))  # D_c = 8 mm
    with pytest.raises(InputError, match="differs from the workspace"):
        plan(QUERY, wider)
    with pytest.raises(InputError, match="clearance is the workspace's"):
        WS.query(clearance_mm=8.0)
    with pytest.raises(InputError, match="needs a Workspace"):
        plan(QUERY, (DISK_MAP, FIELD))
