"""Monte Carlo robustness study: plan, then follow under drawn tissue, sensing, registration and
brain-shift uncertainty; success rates with Wilson intervals, per controller.

Run i draws from numpy's generator seeded by SeedSequence([seed, i]), so its draws, and hence its
result, do not depend on how many workers run it or where. Every controller sees the same draws
(a paired comparison). BLAS runs single-threaded throughout (threadpoolctl): its summation order
depends on the thread count, which differs between a shell, a process pool and a Dask worker
(Dask sets OPENBLAS_NUM_THREADS=1), and would change results in the last bits. Work is spread with concurrent.futures processes (--jobs) or a Dask
distributed scheduler (--scheduler); no scheduling of our own.
"""

import contextlib
import math
import os
import signal
import sys
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np
from threadpoolctl import threadpool_limits

from planner.errors import InputError
from planner.io import finite_float
from planner.limits import (MAX_DELAY_S, MAX_GAIN_ERROR_STD, MAX_KAPPA_DISTURBANCE, MAX_NOISE_DEG, MAX_NOISE_MM,
                            MAX_TARGET_SHIFT_MM, check_at_most, check_registration)
from planner.scenario import Scenario
from sting_sim.signals import sigint_deferred

SCHEMA = "sting-montecarlo/1"
Z95 = 1.959963984540054  # two-sided 95 % normal quantile


@dataclass(frozen=True)
class Spreads:
    """Standard deviations of the drawn uncertainties (normal distributions).

    gain_error_std: relative tissue gain error; kappa_disturbance_std [1/mm]; noise_mm, noise_deg:
    tracker noise std (fixed per run, its sequence drawn); delay_s: actuation delay (fixed);
    registration_mm, registration_deg: error of the true entry pose per axis; target_shift_mm:
    brain shift of the lesion per axis after planning."""

    gain_error_std: float = 0.0
    kappa_disturbance_std: float = 0.0
    noise_mm: float = 0.0
    noise_deg: float = 0.0
    delay_s: float = 0.0
    registration_mm: float = 0.0
    registration_deg: float = 0.0
    target_shift_mm: float = 0.0


SPREAD_NAMES = tuple(f.name for f in fields(Spreads))


def spreads_from(table: dict, overrides: dict, where: str) -> Spreads:
    """Spreads from a scenario's [montecarlo] table, then command-line overrides; all finite, >= 0."""
    unknown = set(table) - set(SPREAD_NAMES)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {sorted(unknown)} in [montecarlo]; allowed: {list(SPREAD_NAMES)}")
    values = {**table, **{k: v for k, v in overrides.items() if v is not None}}
    values = {key: finite_float(v, f"montecarlo.{key}") for key, v in values.items()}
    for key, v in values.items():
        if v < 0:
            raise InputError(f"montecarlo.{key} is a spread and must be >= 0, got {v}")
    for key, limit, unit in (("delay_s", MAX_DELAY_S, "s"), ("noise_mm", MAX_NOISE_MM, "mm"),
                             ("noise_deg", MAX_NOISE_DEG, "deg"),
                             ("kappa_disturbance_std", MAX_KAPPA_DISTURBANCE, "/mm"),
                             ("gain_error_std", MAX_GAIN_ERROR_STD, ""),
                             ("target_shift_mm", MAX_TARGET_SHIFT_MM, "mm")):
        check_at_most(f"montecarlo.{key}", values.get(key, 0.0), limit, unit)
    check_registration(values.get("registration_mm", 0.0), math.radians(values.get("registration_deg", 0.0)),
                       ("montecarlo.registration_mm", "montecarlo.registration_deg"))
    return Spreads(**values)


@dataclass(frozen=True)
class Draw:
    """One run's draws: gain error, curvature disturbance [1/mm], entry-pose error (mm, mm, rad),
    target shift (mm, mm) and the tracker-noise seed; optionally this run's own tracker noise std
    [mm, deg] and actuation delay [s] (None: the study's, from its Spreads)."""

    gain_error: float
    kappa_disturbance: float
    registration: tuple[float, float, float]
    target_shift: tuple[float, float]
    noise_seed: int
    noise_mm: float | None = None
    noise_deg: float | None = None
    delay_s: float | None = None


def draw(spreads: Spreads, seed: int, run: int) -> Draw:
    rng = np.random.default_rng(np.random.SeedSequence([seed, run]))
    g = float(np.clip(rng.normal(0.0, spreads.gain_error_std), -0.9, 0.9))  # a gain stays positive
    kd = float(rng.normal(0.0, spreads.kappa_disturbance_std))
    reg = rng.normal(0.0, 1.0, 3) * [spreads.registration_mm, spreads.registration_mm,
                                     math.radians(spreads.registration_deg)]
    shift = rng.normal(0.0, 1.0, 2) * spreads.target_shift_mm
    return Draw(g, kd, tuple(map(float, reg)), tuple(map(float, shift)), int(rng.integers(2**31)))


@dataclass(frozen=True)
class Task:
    """Everything a worker needs for one run (picklable)."""

    run: int
    controller: str
    draw: Draw
    spreads: Spreads
    scenario_path: str
    plan_start: tuple[float, float, float]
    plan_coeffs: tuple[float, ...]
    plan_length: float
    plan_theta_T: float
    oracle_preop: bool  # plan to the shifted target before insertion (perfect pre-operative knowledge)
    omega: float | None = None  # controller bandwidth [rad/mm]; None: the law's default
    speed: float | None = None  # insertion speed [mm/s]; None: the probe's
    replan_every_mm: float = 0.0  # on-line replanning every this many mm (0: the pre-operative plan)
    observe_every_mm: float = 5.0  # target imaging every this many mm of insertion
    target_sigma_mm: float = 0.3  # imaging noise per axis [mm]
    replan_start: str = "reference"  # planner.replan.ReplanSettings.start_from

    @property
    def arm(self) -> str:
        return arm_label(self.controller, self.replan_every_mm, self.oracle_preop)


def arm_label(controller: str, replan_every_mm: float = 0.0, oracle_preop: bool = False) -> str:
    """An arm's name: the controller, '+replan<MM>mm' with on-line replanning, '+oracle-preop' for
    the reference arm planned to the shifted target before insertion."""
    if oracle_preop:
        return f"{controller}+oracle-preop"
    return controller if replan_every_mm == 0 else f"{controller}+replan{replan_every_mm:g}mm"


@lru_cache(maxsize=4)
def _workspace(scenario_path: str):
    """Per-process cache: the scenario's workspace (map, probe, clearance field) and query."""
    from planner.workspace import Workspace

    ws = Workspace.from_scenario(scenario_path)
    return ws, ws.query()


def run_task(task: Task) -> dict:
    """Plan (oracle arm) and simulate one run, replanning on line in a replanning arm; the CSV row:
    draws and every sim metric (and, under "_replan_times_s", each replan's time). A run
    that raises (say, a registration error that starts the tip off the map) becomes a failed row
    whose `error` names the exception, so one bad draw never aborts a study."""
    with _single_threaded_blas():
        try:
            return _run_task_3d(task) if isinstance(task, Task3D) else _run_task(task)
        except Exception as exc:  # not KeyboardInterrupt: Ctrl-C still stops the study
            error = f"{type(exc).__name__}: {exc}".replace("\n", " ")
            draw_row = _draw_row_3d(task) if isinstance(task, Task3D) else _draw_row(task)
            return {**draw_row, "planned": not task.oracle_preop, "passed": False, "reached_target": False,
                    "end_reason": f"error: {error}", "error": error}


def _draw_row(task: Task) -> dict:
    """The CSV columns that describe the run's draws."""
    d = task.draw
    return {"run": task.run, "controller": task.controller, "arm": task.arm, "replan_every_mm": task.replan_every_mm,
            "oracle_preop": task.oracle_preop, "gain_error": d.gain_error,
            "kappa_disturbance": d.kappa_disturbance, "registration_dx_mm": d.registration[0],
            "registration_dy_mm": d.registration[1], "registration_dtheta_rad": d.registration[2],
            "target_shift_dx_mm": d.target_shift[0], "target_shift_dy_mm": d.target_shift[1],
            "noise_seed": d.noise_seed, **_per_run_settings(task), "planned": True}


def _run_task(task: Task) -> dict:
    from controllers.reference import PathReference
    from sting_sim.diagram import Disturbances
    from sting_sim.run import RunConfig, simulate
    from sting_sim.scoring import outside_design_range, score

    ws, query = _workspace(task.scenario_path)
    probe, riskmap, field_ = ws.probe, ws.riskmap, ws.field
    d, sp = task.draw, task.spreads
    target = (query.target[0] + d.target_shift[0], query.target[1] + d.target_shift[1])
    reference = _plan_reference(task.plan_start, task.plan_coeffs, task.plan_length)
    path, theta_T = reference.path, task.plan_theta_T
    row = {**_draw_row(task), "outside_design_range": outside_design_range(d.gain_error, d.kappa_disturbance, probe)}
    if task.oracle_preop:
        shifted = replace(query, target=(target[0], target[1], query.target[2]))
        chosen = _plan_or_none(shifted, ws)
        if chosen is None:
            return {**row, "planned": False, "passed": False, "reached_target": False,
                    "end_reason": "no feasible plan to the shifted target"}
        path, theta_T = chosen.path, chosen.theta_T
        reference = PathReference(path)
    dist = Disturbances(gain_error=d.gain_error, kappa_disturbance=d.kappa_disturbance,
                        noise_mm=_either(d.noise_mm, sp.noise_mm), noise_deg=_either(d.noise_deg, sp.noise_deg),
                        delay_s=_either(d.delay_s, sp.delay_s), initial_error=d.registration, seed=d.noise_seed)
    speed = task.speed or probe.speed_mm_s
    config = RunConfig(controller=task.controller, omega=task.omega, speed=speed)
    setup = None
    if task.replan_every_mm > 0:
        from sting_sim.replanning import make_setup

        setup = make_setup(query, riskmap, field_, probe, path, theta_T, d.target_shift, task.replan_every_mm,
                           task.observe_every_mm, task.target_sigma_mm, d.noise_seed, task.replan_start,
                           sp.target_shift_mm if sp.target_shift_mm > 0 else None)
    log = simulate(path, probe, riskmap.grid, config, dist, reference, setup)
    theta_T = next((r["theta_T"] for r in reversed(log.replans) if r["status"] == "replanned"), theta_T)
    metrics = score(log, reference, field_, probe, target, theta_T, speed)
    return {**row, **metrics, "wall_s": log.wall_s, "_replan_times_s": [r["plan_time_s"] for r in log.replans],
            "_replan_stages": [r["stage"] if r["status"] == "replanned" else "kept" for r in log.replans]}


@lru_cache(maxsize=4)
def _plan_reference(start: tuple, coeffs: tuple, length: float):
    """Per-process cache: the pre-operative plan's tracking reference (every run of a study follows
    the same plan; the reference is read-only, so runs can share it)."""
    from controllers.reference import PathReference
    from planner.curvature_path import CurvaturePath

    return PathReference(CurvaturePath(start, np.array(coeffs), length))


def _plan_or_none(query, ws):
    """The selected candidate of a plan to a shifted target, or None when there is none or the
    target has moved off the map or into Avoid."""
    from planner.workspace import plan

    try:
        return plan(query, ws).selected_candidate
    except InputError:
        return None


def _either(own: float | None, study: float) -> float:
    return study if own is None else own


def _per_run_settings(task: Task) -> dict:
    """The CSV columns of the settings this run has of its own (none in a study that draws only
    the spreads' uncertainties, so its rows stay as they were)."""
    d = task.draw
    own = {"noise_mm": getattr(d, "noise_mm", None), "noise_deg": getattr(d, "noise_deg", None),
           "delay_s": getattr(d, "delay_s", None), "omega": task.omega, "speed_mm_s": task.speed}  # 3-D: no own
    return {k: v for k, v in own.items() if v is not None}


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (default 95 %); (0, 1) when n = 0. The
    bounds are held to [0, p] and [p, 1] exactly: at p = 0 or 1 float rounding would otherwise put
    one a few 1e-17 on the wrong side."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


PERCENTILE_METRICS = ("max_tracking_error_mm", "rms_tracking_error_mm", "final_position_error_mm",
                      "min_clearance_mm", "max_abs_kappa")


def summarise(rows: list[dict], arms: list[str]) -> dict:
    """Per arm (sting_sim.montecarlo.arm_label: a controller, with on-line replanning or the
    oracle pre-operative plan): success rate with its Wilson 95 % interval, percentiles of the
    errors and clearance, bound violations, the runs outside the design range of the curvature
    guarantee (sting_sim.scoring.outside_design_range) and those inside it that still passed
    kappa_max (zero by construction), and the replans with percentiles of their times [s]."""
    out = {}
    for c in arms:
        mine = [r for r in rows if r.get("arm", r["controller"]) == c]
        simulated = [r for r in mine if r.get("planned", True) and "max_tracking_error_mm" in r]
        passed = sum(bool(r["passed"]) for r in mine)
        lo, hi = wilson_interval(passed, len(mine))
        pct = {}
        for key in PERCENTILE_METRICS:
            v = np.array([r[key] for r in simulated], float)
            pct[key] = ({"p5": float(np.percentile(v, 5)), "p50": float(np.percentile(v, 50)),
                         "p95": float(np.percentile(v, 95)), "max": float(v.max())} if len(v) else None)
        out[c] = {
            "runs": len(mine), "passed": passed,
            "success_rate": passed / len(mine) if mine else None, "wilson95": [lo, hi],
            "reached_target": sum(bool(r["reached_target"]) for r in mine),
            "no_plan": sum(not r.get("planned", True) for r in mine),
            "runs_with_bound_violations": sum(r.get("bound_violations", 0) > 0 for r in simulated),
            "bound_violations_total": int(sum(r.get("bound_violations", 0) for r in simulated)),
            "outside_design_range": sum(bool(r.get("outside_design_range", False)) for r in mine),
            "runs_with_kappa_violations_in_design_range": sum(
                r.get("kappa_violations", 0) > 0 and not r.get("outside_design_range", False) for r in simulated),
            "percentiles": pct,
            "replans": int(sum(r.get("replans", 0) for r in simulated)),
            "replan_time_s": _replan_times([t for r in mine for t in r.get("_replan_times_s", ())]),
            "replans_by_outcome": _count([s for r in mine for s in r.get("_replan_stages", ())]),
        }
    return out


def _count(labels) -> dict:
    """How many replans each stage produced ('kept': the path was kept), most first."""
    counts = {}
    for label in labels:
        counts[label] = counts.get(label, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def _replan_times(times) -> dict | None:
    """p50, p95 and max [s] of every replan's time, None without replans."""
    if not times:
        return None
    v = np.array(times, float)
    return {"count": len(v), "p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max())}


_POOL_WORKER = {"is": False, "limited": False}  # this process is a --jobs worker; its BLAS limit is set for good


def _single_threaded_blas():
    """BLAS single-threaded for one run (the module docstring says why). threadpoolctl scans the
    loaded libraries each time (about 3 ms, 2 % of a run), so a --jobs worker, which runs nothing
    else, keeps the limit for good once its first run has loaded every library a run uses."""
    if _POOL_WORKER["limited"]:
        return contextlib.nullcontext()
    if not _POOL_WORKER["is"]:
        return threadpool_limits(limits=1)
    return _limit_for_good()


@contextlib.contextmanager
def _limit_for_good():
    with threadpool_limits(limits=1):
        yield
    threadpool_limits(limits=1)  # no context: the limit stays
    _POOL_WORKER["limited"] = True


def _ignore_sigint():
    """The --jobs workers' initializer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and keeps what finished
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"  # a BLAS first loaded after the limit is set for good (see _single_threaded_blas)
    _POOL_WORKER["is"] = True


def execute(tasks: list[Task], jobs: int, scheduler: str | None, progress,
            stop: threading.Event | None = None) -> tuple[list[dict], bool]:
    """Run the tasks (in process, in `jobs` processes, or on a Dask scheduler); returns the
    finished rows sorted by (controller, run) and whether Ctrl-C (or a dead worker) stopped it
    early. Ctrl-C is never raised inside Drake: in process it ends the run under way at its next
    step (sting_sim.run.advance), worker processes are terminated, a Dask study's runs cancelled;
    pass the Event of an enclosing sigint_deferred() as `stop`, or one is installed here."""
    rows: list[dict] = []
    with contextlib.nullcontext(stop) if stop is not None else sigint_deferred() as stop:
        try:
            if scheduler:
                _execute_dask(tasks, scheduler, rows, progress, stop)
            elif jobs == 1:
                _collect(map(run_task, tasks), rows, progress, stop)
            else:
                _execute_processes(tasks, jobs, rows, progress, stop)
            interrupted = False
        except KeyboardInterrupt:
            interrupted = True
        except BrokenProcessPool:  # a worker was killed (out of memory, kill -9): keep what finished
            print("sting-sim: a worker process died; keeping the finished runs", file=sys.stderr)
            interrupted = True
    order = {a: i for i, a in enumerate(dict.fromkeys(t.arm for t in tasks))}
    return sorted(rows, key=lambda r: (order[r["arm"]], r["run"])), interrupted


def _collect(results, rows, progress, stop):
    """Append each finished row (`results` is lazy: no run starts after the check); raise
    KeyboardInterrupt once Ctrl-C has set `stop`."""
    for row in results:
        rows.append(row)
        progress()
        if stop.is_set():
            raise KeyboardInterrupt


def _execute_processes(tasks, jobs, rows, progress, stop):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_ignore_sigint)
    futures = [pool.submit(run_task, t) for t in tasks]
    try:
        _collect(_as_finished(futures, stop), rows, progress, stop)
    except KeyboardInterrupt:  # stop the runs under way and queued now, rather than at exit
        for process in list(pool._processes.values()):  # (no public API before Python 3.14)
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _as_finished(futures, stop: threading.Event, poll_s: float = 0.1):
    """The futures' results as they finish; KeyboardInterrupt within `poll_s` [s] of Ctrl-C setting
    `stop`, without waiting for a run to finish (the parent's Ctrl-C only sets the flag, and a
    blocking wait would resume after it)."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending = set(futures)
    while pending:
        done, pending = wait(pending, timeout=poll_s, return_when=FIRST_COMPLETED)
        for fut in done:
            yield fut.result()
        if stop.is_set():
            raise KeyboardInterrupt


def connect(scheduler: str):
    """A Dask client for `scheduler` (a tcp:// address), or InputError if it cannot be reached."""
    if not scheduler.startswith("tcp://"):
        raise InputError(f"--scheduler must be a tcp://HOST:PORT address, got {scheduler!r}")
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install -e '.[cluster]'") from None
    try:
        return Client(scheduler, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {type(exc).__name__}") from None


def _execute_dask(tasks, scheduler, rows, progress, stop):
    from distributed import as_completed

    client = connect(scheduler)
    futures = client.map(run_task, tasks, pure=False)
    try:
        _collect(_dask_finished(as_completed(futures), stop), rows, progress, stop)
    except KeyboardInterrupt:
        client.cancel(futures)
        raise
    finally:
        client.close()


def _dask_finished(finished, stop: threading.Event, poll_s: float = 0.1):
    """The results of a distributed.as_completed as they finish; KeyboardInterrupt within `poll_s`
    [s] of Ctrl-C setting `stop` (its own iteration waits for the next result)."""
    while not finished.is_empty():
        for fut in finished.next_batch(block=False):
            yield fut.result()
        if stop.is_set():
            raise KeyboardInterrupt
        time.sleep(poll_s)


def make_tasks(scenario: Scenario, spreads: Spreads, chosen, runs: int, seed: int, controllers,
               oracle_preop: bool = False, replan_every=(0.0,), observe_every_mm: float = 5.0,
               target_sigma_mm: float = 0.3, replan_start: str = "reference"):
    """One task per run and arm, every arm on the same draws: each controller with each
    `replan_every` [mm] (0: the pre-operative plan kept), and with `oracle_preop` an extra arm
    per controller planned to each run's shifted target before insertion."""
    draws = [draw(spreads, seed, i) for i in range(runs)]
    arms = [(c, float(e), False) for c in controllers for e in replan_every]
    arms += [(c, 0.0, True) for c in controllers] if oracle_preop else []
    return [Task(i, c, draws[i], spreads, str(scenario.path), tuple(chosen.path.start),
                 tuple(float(v) for v in chosen.path.coeffs), chosen.path.length, chosen.theta_T, oracle,
                 replan_every_mm=e, observe_every_mm=observe_every_mm, target_sigma_mm=target_sigma_mm,
                 replan_start=replan_start)
            for c, e, oracle in arms for i in range(runs)]



@dataclass(frozen=True)
class Draw3D:
    """One 3-D run's draws: gain error, the additive curvature vector [1/mm], the entry-pose
    error (dx, dy, dz [mm, world], rx, ry, rz [rad, a rotation vector in the start frame]), the
    target shift (dx, dy, dz) [mm] and the tracker-noise seed."""

    gain_error: float
    kappa_disturbance: tuple[float, float]
    registration: tuple[float, float, float, float, float, float]
    target_shift: tuple[float, float, float]
    noise_seed: int


def draw3d(spreads: Spreads, seed: int, run: int) -> Draw3D:
    """The 3-D twin of `draw`: the same spreads per axis, from the same seeded generator."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, run]))
    g = float(np.clip(rng.normal(0.0, spreads.gain_error_std), -0.9, 0.9))
    kd = rng.normal(0.0, spreads.kappa_disturbance_std, 2)
    reg = rng.normal(0.0, 1.0, 6) * ([spreads.registration_mm] * 3 + [math.radians(spreads.registration_deg)] * 3)
    shift = rng.normal(0.0, 1.0, 3) * spreads.target_shift_mm
    return Draw3D(g, tuple(map(float, kd)), tuple(map(float, reg)), tuple(map(float, shift)), int(rng.integers(2**31)))


@dataclass(frozen=True)
class Task3D:
    """Everything a worker needs for one 3-D run (picklable): the selected 3-D path of the plan,
    followed as planned (3-D studies have no on-line replanning)."""

    run: int
    controller: str
    draw: Draw3D
    spreads: Spreads
    scenario_path: str
    plan_p0: tuple[float, float, float]
    plan_R0: tuple[tuple[float, float, float], ...]
    plan_coeffs1: tuple[float, ...]
    plan_coeffs2: tuple[float, ...]
    plan_length: float
    omega: float | None = None
    speed: float | None = None
    replan_every_mm: float = 0.0  # always: the study code reads these of every task
    oracle_preop: bool = False

    @property
    def arm(self) -> str:
        return arm_label(self.controller)


@lru_cache(maxsize=2)
def _workspace3d(scenario_path: str):
    """Per-process cache: the 3-D scenario's workspace (volume, probe, 3-D clearance field) and query."""
    from planner.workspace3d import Workspace3D

    ws = Workspace3D.from_scenario(scenario_path)
    return ws, ws.query()


def _draw_row_3d(task: Task3D) -> dict:
    d = task.draw
    names = ("dx_mm", "dy_mm", "dz_mm", "rx_rad", "ry_rad", "rz_rad")
    return {"run": task.run, "controller": task.controller, "arm": task.arm, "replan_every_mm": task.replan_every_mm,
            "oracle_preop": task.oracle_preop, "gain_error": d.gain_error, "kappa_disturbance1": d.kappa_disturbance[0],
            "kappa_disturbance2": d.kappa_disturbance[1],
            **{f"registration_{n}": v for n, v in zip(names, d.registration)},
            **{f"target_shift_d{a}_mm": v for a, v in zip("xyz", d.target_shift)},
            "noise_seed": d.noise_seed, **_per_run_settings(task), "planned": True}


def _run_task_3d(task: Task3D) -> dict:
    from planner.path3d import CurvaturePath3D
    from sting_sim.diagram import Disturbances3D
    from sting_sim.run import RunConfig
    from sting_sim.run3d import follow_path3d
    from sting_sim.scoring import outside_design_range

    ws, query = _workspace3d(task.scenario_path)
    d, sp, probe = task.draw, task.spreads, ws.probe
    path = CurvaturePath3D(task.plan_p0, task.plan_R0, task.plan_coeffs1, task.plan_coeffs2, task.plan_length)
    dist = Disturbances3D(gain_error=d.gain_error, kappa_disturbance=d.kappa_disturbance, noise_mm=sp.noise_mm,
                          noise_deg=sp.noise_deg, delay_s=sp.delay_s, initial_error=d.registration, seed=d.noise_seed)
    config = RunConfig(controller=task.controller, omega=task.omega, speed=task.speed or probe.speed_mm_s)
    target = np.asarray(query.target_p) + d.target_shift
    _, log, metrics = follow_path3d(path, ws.volume, ws.field, probe, config, dist, target)
    row = {**_draw_row_3d(task),
           "outside_design_range": outside_design_range(d.gain_error, math.hypot(*d.kappa_disturbance), probe)}
    return {**row, **metrics, "wall_s": log.wall_s}


def make_tasks_3d(scenario_path, spreads: Spreads, chosen, runs: int, seed: int, controllers) -> list[Task3D]:
    """One 3-D task per run and controller, every controller on the same draws; `chosen` is the
    selected planner.fan3d.Candidate3D."""
    draws = [draw3d(spreads, seed, i) for i in range(runs)]
    p = chosen.path
    return [Task3D(i, c, draws[i], spreads, str(scenario_path), tuple(map(float, p.p0)),
                   tuple(tuple(map(float, row)) for row in p.R0), tuple(map(float, p.coeffs1)),
                   tuple(map(float, p.coeffs2)), float(p.length))
            for c in controllers for i in range(runs)]
