"""What every candidate path goes through, in 2-D and in 3-D alike: its figures from samples
along it (certified minimum clearance, planner.clearance; accumulated risk), its verdict against the bounds, and eq. 10
selection over the feasible ones (paper section III-C). Lengths and clearances in mm,
curvatures in 1/mm; the dimension only shows in how the caller sampled the path."""

from dataclasses import replace

import numpy as np

from planner.names import COLLISION, CURVATURE, CURVATURE_RATE, FEASIBLE


def accumulated_risk(s, on_map, risk):
    """Accumulated risk eta = int r ds [mm] per row from samples (B, N+1) along each path at arc
    lengths s [mm]: the risk r in [0, 1] and whether the sample lies on the map or in the volume
    (samples off it count as risk 1). The clearance is the field's certified_clearance."""
    r = np.where(on_map, risk, 1.0)
    return np.sum((r[:, 1:] + r[:, :-1]) / 2 * np.diff(s, axis=1), axis=1)


def evaluate_in_chunks(paths: list, groups, figures, limits) -> list:
    """(violations, metrics) of every path, whatever its dimension: `groups` (lists of indices
    into `paths`) are evaluated together by `figures(group) -> (clearance [mm], risk [mm],
    max |kappa| [1/mm], max |dkappa/ds| [1/mm²])`, arrays over the group's paths; then `verdict`
    against `limits`."""
    out = [None] * len(paths)
    for rows in groups:
        group = [paths[i] for i in rows]
        for i, p, *values in zip(rows, group, *(np.asarray(v).tolist() for v in figures(group))):
            out[i] = verdict(p.length, *values, limits)
    return out


def with_verdict(candidate, path, stage: str, violations, metrics):
    """`candidate` (a 2-D or 3-D fan candidate) holding `path` from `stage`, with its verdict:
    status the first violation or feasible, the metrics of `verdict`."""
    status = violations[0] if violations else FEASIBLE
    return replace(candidate, path=path, stage=stage, status=status, violations=tuple(violations), **metrics)


def verdict(length: float, clearance: float, risk: float, max_k: float, max_dk: float, limits):
    """(violations, metrics) of one path; `limits` has kappa_max [1/mm], dkappa_max [1/mm²] and
    clearance_mm [mm] (a PlanQuery in 2-D or 3-D)."""
    violations = []
    if max_k > limits.kappa_max:
        violations.append(CURVATURE)
    if max_dk > limits.dkappa_max:
        violations.append(CURVATURE_RATE)
    if clearance < limits.clearance_mm:
        violations.append(COLLISION)
    metrics = dict(length=length, min_clearance_mm=clearance, risk=risk, max_abs_kappa=max_k, max_abs_dkappa=max_dk)
    return tuple(violations), metrics


def select(candidates: list, weights) -> tuple[list, int | None]:
    """Eq. 10 over the feasible candidates: C = a phi/max phi + b (1 - psi/max psi) + g eta/max eta
    (phi length, psi minimum clearance, eta accumulated risk). Returns candidates with `cost` set
    and the index of the minimum (the first on ties), or None when none is feasible. Candidates
    are any frozen dataclasses with status, length, min_clearance_mm, risk and cost."""
    feasible = [i for i, c in enumerate(candidates) if c.status == FEASIBLE]
    if not feasible:
        return candidates, None
    alpha, beta, gamma = weights
    phi = np.array([candidates[i].length for i in feasible])
    psi = np.array([candidates[i].min_clearance_mm for i in feasible])
    eta = np.array([candidates[i].risk for i in feasible])

    def ratio(v):
        return v / v.max() if v.max() > 0 else np.zeros_like(v)

    cost = alpha * ratio(phi) + beta * (1 - ratio(psi)) + gamma * ratio(eta)
    out = list(candidates)
    for i, c in zip(feasible, cost):
        out[i] = replace(candidates[i], cost=float(c))
    return out, feasible[int(np.argmin(cost))]
