"""The `sting-sim` command. Each subcommand imports only what it needs (Drake only to simulate)."""

import argparse
import importlib
import os
import re
import sys
from pathlib import Path

from controllers.laws import DEFAULT_LAW, LAWS
from planner.errors import InputError
from planner.names import METHODS, OPTIMIZERS
from sting_sim.cli.args import integer, parse_floats, path

INTERRUPTED_EXIT = 130
BROKEN_PIPE_EXIT = 141  # 128 + SIGPIPE, what a shell reports for a process killed by it


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2 (its default prints the usage as well), and
    values that start with a negative number taken as values: `--start -5,3,0,0`."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # argparse's own takes only '-5' or '-.5'; '-inf' and '-nan' are values too, refused as such
        self._negative_number_matcher = re.compile(r"^-(\.?\d|inf|nan)", re.IGNORECASE)

    def error(self, message):
        """Exit 2 with `sting-sim: error: [COMMAND: ]MESSAGE`, the form of every other error (a
        subcommand's parser is named 'sting-sim COMMAND')."""
        root, _, command = self.prog.partition(" ")
        self.exit(2, f"{root}: error: {command + ': ' if command else ''}{message}\n")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version  # here: 15-25 ms that only --version needs

    try:
        return version("sting-sim")
    except PackageNotFoundError:  # running from a checkout that was never installed
        return "unknown"


class _VersionAction(argparse.Action):
    """--version, which looks the installed version up only when it is asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, help="show the version and exit"):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"sting-sim {_version()}")
        parser.exit()


def _deferred(module: str, function: str):
    """A command that imports sting_sim.cli.<module> only when it runs (so that `sting-sim
    --help` and the other commands do not load Drake, matplotlib or the planner)."""
    def run(args) -> int:
        return getattr(importlib.import_module(f"sting_sim.cli.{module}"), function)(args)

    return run


def _cmd_spiral(args) -> int:
    from sting_sim.cli import spiral as spiral_cmd

    if args.batch:
        if args.start or args.goal:
            raise InputError("--batch cannot be combined with --start/--goal")
        return spiral_cmd.run_batch(Path(args.batch), Path(args.out) if args.out else None)
    if not (args.start and args.goal):
        raise InputError("spiral needs --start and --goal, or --batch FILE")
    if args.out:
        raise InputError("--out is for --batch; a single spiral is printed (--json for JSON)")
    start = parse_floats(args.start, 4, "--start")
    goal = parse_floats(args.goal, 4, "--goal")
    return spiral_cmd.run_single(start, goal, args.json)


def _add_disturbance_options(p) -> None:
    p.add_argument("--gain-error", type=float, default=0.0, metavar="E",
                   help="tissue gain error: true curvature gain k (1 + E) (e.g. 0.2)")
    p.add_argument("--kappa-disturbance", type=float, default=0.0, metavar="K", help="additive curvature [1/mm]")
    p.add_argument("--noise-mm", type=float, default=0.0, metavar="S", help="tip position noise std [mm]")
    p.add_argument("--noise-deg", type=float, default=0.0, metavar="S", help="tip heading noise std [deg]")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="actuation delay [s]")
    p.add_argument("--seed", type=integer, default=0, metavar="N", help="noise seed")


def _add_fail_fast_option(p) -> None:
    p.add_argument("--fail-fast", action="store_true",
                   help="stop the run at the first sample beyond the probe's limits (|kappa| > kappa_max, an offset "
                        "rate beyond offset_rate_max), say where on one line, write the outputs up to it "
                        "(\"stopped_at\" in the JSON) and exit 4")


def _add_live_view_options(p) -> None:
    p.add_argument("--meshcat", action="store_true",
                   help="stream the run to Drake's Meshcat server while it goes (localhost only; the URL on stderr), "
                        "besides the saved recording")
    p.add_argument("--realtime-rate", type=float, metavar="R",
                   help="with --meshcat: pace the run at R times real time (default 1; 0: as fast as it runs)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sting-sim", description=(
        "Plan and simulate STING probe paths. Units: mm, rad, 1/mm; world frame: origin at the map's "
        "bottom-left corner, x right, y up, heading counter-clockwise from +x."))
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("spiral", help="solve a cubic curvature spiral between two postures",
                       description="Solve kappa(s) = k0 + a s + b s^2 + c s^3 meeting both end postures.")
    p.add_argument("--start", metavar="X,Y,THETA,KAPPA", help="start posture (mm, mm, rad, 1/mm)")
    p.add_argument("--goal", metavar="X,Y,THETA,KAPPA", help="goal posture (mm, mm, rad, 1/mm)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--batch", type=path, metavar="IN.json", help='JSON list of {"start": [...], "goal": [...]}')
    p.add_argument("--out", type=path, metavar="OUT.json", help="with --batch: write results here instead of stdout")
    p.set_defaults(func=_cmd_spiral)

    p = sub.add_parser("plan", help="plan a fan of paths and select one (paper eq. 10)",
                       description="Plan curvature-polynomial paths over a fan of arrival headings, "
                                   "avoid obstacles, check the probe's bounds and select by eq. 10; with "
                                   "--entry-span and --entry-step, over entry points along the brain outline too. "
                                   "Exit 0 with a selected path, 3 when none is feasible, 2 on bad input.")
    p.add_argument("--scenario", type=path, metavar="FILE", help="scenario TOML (data/scenarios/*.toml)")
    p.add_argument("--out", type=path, default="out", metavar="DIR", help="output folder (default: out/)")
    p.add_argument("--map", type=path, metavar="PNG", help="risk map, overriding the scenario's")
    p.add_argument("--probe", type=path, metavar="TOML", help="probe model, overriding the scenario's")
    p.add_argument("--start", metavar="X,Y,THETA,KAPPA", help="entry posture (mm, mm, rad, 1/mm)")
    p.add_argument("--target", metavar="X,Y,KAPPA", help="target (mm, mm, 1/mm)")
    p.add_argument("--theta-range", metavar="A:B:N", help="N absolute arrival headings from A to B [rad]")
    p.add_argument("--weights", metavar="ALPHA,BETA,GAMMA", help="eq. 10 weights: length, clearance, risk (sum 1)")
    p.add_argument("--kappa-max", metavar="K", help="curvature bound [1/mm], overriding the probe's")
    p.add_argument("--method", choices=METHODS,
                   help="obstacle method (default: the scenario's, else sting)")
    p.add_argument("--optimizer", choices=OPTIMIZERS,
                   help="how the sting method deforms candidates: batched Gauss-Newton (default) or one SLSQP "
                        "run each (the reference)")
    p.add_argument("--weights-figure", action="store_true", help="also write plan_weights.png (paper Fig. 6)")
    p.add_argument("--entry-span", metavar="MM",
                   help="entry search: candidate entries along the brain outline within +-MM of the entry "
                        "(arc length), at its depth, heading along the inward normal; one eq. 10 selection "
                        "over every entry's fan (needs --entry-step)")
    p.add_argument("--entry-step", metavar="MM", help="entry search: spacing of the entries along the outline [mm]")
    p.add_argument("--entry-headings", metavar="A:B:N",
                   help="entry search: N headings per entry from A to B [rad] relative to the inward normal "
                        "(default: the normal)")
    p.set_defaults(func=_deferred("plan", "run"))

    p = sub.add_parser("plan3d", help="plan a cone of 3-D paths in a risk volume and select one (eq. 10)",
                       description="Plan 3-D paths with two curvature polynomials in a rotation-minimising frame "
                                   "over a cone of arrival directions in a NIfTI risk volume, avoid obstacles "
                                   "(3-D clearance field), check |kappa| and |dkappa/ds| exactly and select by "
                                   "eq. 10; write plan3d.json, plan3d.png and plan3d.html. Exit 0 with a selected "
                                   "path, 3 when none is feasible, 2 on bad input.")
    p.add_argument("--scenario", type=path, metavar="FILE", help="3-D scenario TOML (e.g. default3d)")
    p.add_argument("--volume", type=path, metavar="NIFTI", help="risk volume (.nii/.nii.gz), overriding the scenario's")
    p.add_argument("--probe", type=path, metavar="TOML", help="probe model (default: the scenario's, else the bundled one)")
    p.add_argument("--start", metavar="X,Y,Z,DX,DY,DZ",
                   help="entry point [mm] and insertion direction (world RAS); the start frame's N1 is the "
                        "world axis least aligned with it")
    p.add_argument("--target", metavar="X,Y,Z", help="target point [mm]")
    p.add_argument("--start-kappa", metavar="K1,K2", help="start curvature in the start frame [1/mm] (default 0)")
    p.add_argument("--target-kappa", metavar="K1,K2", help="arrival curvature in the transported frame [1/mm] (default 0)")
    p.add_argument("--cone", metavar="DEG", help="half-angle of the cone of arrival directions around the "
                                                 "entry-to-target direction [deg] (default: the scenario's, else 15)")
    p.add_argument("--count", metavar="N", help="arrival directions in the cone (default: the scenario's, else 121)")
    p.add_argument("--kappa-max", metavar="K", help="curvature bound [1/mm], overriding the probe's")
    p.add_argument("--weights", metavar="ALPHA,BETA,GAMMA", help="eq. 10 weights: length, clearance, risk (sum 1)")
    p.add_argument("--method", choices=("sting", "cubic"), help="obstacle method (default: the scenario's, else sting)")
    p.add_argument("--out", type=path, default="out3d", metavar="DIR", help="output folder (default: out3d/)")
    p.set_defaults(func=_deferred("plan3d", "run"))

    p = sub.add_parser("simulate3d", help="follow a 3-D plan in a closed-loop Drake simulation",
                       description="Simulate the probe tip in space following plan3d.json's selected path (3-D "
                                   "tracking controller, curvature-vector bound by construction); write sim3d.json, "
                                   "tracking3d.png and recording3d.html. Exit 0 if the run passed, 4 if not, "
                                   "2 on bad input.")
    p.add_argument("--plan", type=path, required=True, metavar="PLAN3D.json", help="plan from `sting-sim plan3d`")
    p.add_argument("--out", type=path, default="out3d", metavar="DIR", help="output folder (default: out3d/)")
    p.add_argument("--probe", type=path, metavar="TOML", help="probe model (default: the bundled one)")
    p.add_argument("--controller", choices=sorted(LAWS), default=DEFAULT_LAW, help=f"(default {DEFAULT_LAW})")
    p.add_argument("--omega", type=float, metavar="W", help="closed-loop bandwidth [rad/mm] (default: the law's)")
    p.add_argument("--speed", type=float, metavar="V", help="insertion speed [mm/s] (default: the probe's)")
    p.add_argument("--gain-error", type=float, default=0.0, metavar="E",
                   help="tissue gain error: true curvature gain k (1 + E), both offsets")
    p.add_argument("--kappa-disturbance", metavar="K1,K2", help="additive body-frame curvature vector [1/mm]")
    p.add_argument("--noise-mm", type=float, default=0.0, metavar="S", help="tip position noise std per axis [mm]")
    p.add_argument("--noise-deg", type=float, default=0.0, metavar="S", help="tip orientation noise std per axis [deg]")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="actuation delay [s]")
    p.add_argument("--registration", metavar="DX,DY,DZ,RX,RY,RZ",
                   help="registration error of the true start pose: position [mm, world] and a rotation vector "
                        "[rad] in the start frame")
    p.add_argument("--seed", type=integer, default=0, metavar="N", help="noise seed")
    _add_fail_fast_option(p)
    _add_live_view_options(p)
    p.set_defaults(func=_deferred("simulate3d", "run_simulate3d"))

    p = sub.add_parser("demo3d", help="plan default3d and follow it in the 3-D closed loop",
                       description="plan3d on data/scenarios/default3d.toml, then simulate3d with the default "
                                   "controller in nominal tissue; writes plan3d.json, plan3d.png, plan3d.html, "
                                   "sim3d.json, tracking3d.png and recording3d.html.")
    p.add_argument("--out", type=path, default="out3d", metavar="DIR", help="output folder (default: out3d/)")
    _add_live_view_options(p)
    p.set_defaults(func=_deferred("simulate3d", "run_demo3d"))

    p = sub.add_parser("simulate", help="follow a plan in a closed-loop Drake simulation",
                       description="Simulate the probe following plan.json's selected path; write "
                                   "sim.json, tracking.png and recording.html. Exit 0 if the run passed, "
                                   "4 if it did not, 2 on bad input.")
    p.add_argument("--plan", type=path, required=True, metavar="PLAN.json", help="a plan written by sting-sim plan")
    p.add_argument("--controller", choices=list(LAWS), default=DEFAULT_LAW,
                   help=f"tracking law (default: {DEFAULT_LAW})")
    p.add_argument("--omega", type=float, metavar="W", help="feedback bandwidth [rad/mm] (default 0.05)")
    p.add_argument("--speed", type=float, metavar="V", help="insertion speed [mm/s] (default: the probe's)")
    p.add_argument("--probe", type=path, metavar="TOML", help="probe model (default: models/sting_4mm.toml)")
    p.add_argument("--out", type=path, default="out", metavar="DIR", help="output folder (default: out/)")
    _add_disturbance_options(p)
    p.add_argument("--target-shift", metavar="DX,DY",
                   help="brain shift [mm]: the target moves from its planned position by DX,DY, linearly with "
                        "insertion depth (all of it at the planned length); scored against the moved target")
    p.add_argument("--replan-every", type=float, default=0.0, metavar="MM",
                   help="replan on line every MM of insertion, and at once when the predicted end error exceeds "
                        "the control-error budget (default 0: the pre-operative plan)")
    p.add_argument("--observe-every", type=float, metavar="MM",
                   help="intra-operative imaging of the target every MM of insertion (default 5)")
    p.add_argument("--target-sigma", type=float, metavar="MM",
                   help="imaging noise std per axis [mm] (default 0.3, ultrasound-like)")
    p.add_argument("--replan-start", choices=("tip", "reference"),
                   help="a replanned path branches off the current path at the tip's progress, keeping the error "
                        "integral (default), or starts at the tracked tip")
    _add_fail_fast_option(p)
    _add_live_view_options(p)
    p.set_defaults(func=_deferred("simulate", "run_simulate"))

    p = sub.add_parser("demo", help="plan the default scenario and simulate it (the main job)",
                       description="Plan data/scenarios/default.toml and follow it with the chained-form "
                                   "controller: plan.json, plan.png, sim.json, tracking.png, recording.html.")
    p.add_argument("--out", type=path, default="out", metavar="DIR", help="output folder (default: out/)")
    _add_live_view_options(p)
    p.set_defaults(func=_deferred("simulate", "run_demo"))

    p = sub.add_parser("montecarlo", help="robustness study: many plan-then-follow runs under uncertainty",
                       description="Draw tissue gain and curvature disturbances, tracker noise, entry-pose "
                                   "(registration) error and a target shift per run; simulate every controller on "
                                   "the same draws; write runs.csv, summary.json (Wilson 95 % intervals) and "
                                   "montecarlo.png. Spreads come from the scenario's [montecarlo] table; options "
                                   "override them. Exit 130 after Ctrl-C (finished runs kept), 2 on bad input.")
    p.add_argument("--scenario", type=path, required=True, metavar="FILE", help="scenario TOML")
    p.add_argument("--runs", type=integer, required=True, metavar="N", help="runs per controller")
    p.add_argument("--seed", type=integer, default=0, metavar="S", help="master seed (results do not depend on --jobs)")
    p.add_argument("--controller", action="append", metavar="NAME",
                   help=f"{', '.join(LAWS)}; repeat to compare (default: {DEFAULT_LAW})")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=integer, default=1, metavar="J", help="local worker processes (default 1)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--oracle-preop", action="store_true",
                   help="add a reference arm per controller planned to each run's shifted target before insertion "
                        "(perfect pre-operative knowledge of the shift)")
    p.add_argument("--replan", action="store_true", help=argparse.SUPPRESS)  # renamed: a one-line error
    p.add_argument("--replan-every", type=float, action="append", metavar="MM",
                   help="on-line replanning every MM of insertion (0: the pre-operative plan); repeat for arms, "
                        "all on the same draws (default 0)")
    p.add_argument("--observe-every", type=float, metavar="MM", help="target imaging every MM of insertion (default 5)")
    p.add_argument("--target-sigma", type=float, metavar="MM", help="target imaging noise std per axis (default 0.3)")
    p.add_argument("--replan-start", choices=("tip", "reference"),
                   help="where a replanned path starts: the current path at the tip's progress (default) or the "
                        "tracked tip")
    p.add_argument("--out", type=path, default="out", metavar="DIR", help="output folder (default: out/)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    for name, unit in (("gain_error_std", "relative"), ("kappa_disturbance_std", "1/mm"), ("noise_mm", "mm"),
                       ("noise_deg", "deg"), ("delay_s", "s"), ("registration_mm", "mm"),
                       ("registration_deg", "deg"), ("target_shift_mm", "mm")):
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=float, metavar="X",
                       help=f"override the scenario's {name} [{unit}]")
    p.set_defaults(func=_deferred("montecarlo", "run"))

    p = sub.add_parser("riskmap", help="build a risk map (PNG) or a risk volume (NIfTI)",
                       description="Build a six-level risk map from a coronal slice of the MNI ICBM152 2009a "
                                   "template bundled with nilearn (pip install -e '.[atlas]'), the template's "
                                   "3-D risk volume, or a risk volume from your own label volume.")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--mni-y", type=float, metavar="Y", help="coronal slice, MNI y [mm] (--out PNG)")
    mode.add_argument("--volume", action="store_true", help="the whole template in 3-D at 1 mm (--out NIfTI)")
    mode.add_argument("--nifti", type=path, metavar="LABELS", help="integer label volume (.nii/.nii.gz), with --labels")
    p.add_argument("--labels", type=path, metavar="MAP", help="TOML mapping labels to level names (schema sting-labels/1)")
    p.add_argument("--lut", type=path, metavar="FILE",
                   help="label names, for MAP's [names] patterns and the printed table: a FreeSurfer colour "
                        "table (FreeSurferColorLUT.txt) or an index,name CSV")
    p.add_argument("--out", type=path, required=True, metavar="FILE",
                   help="output: a PNG (a .toml sidecar is written beside it) or a .nii/.nii.gz volume")
    p.set_defaults(func=_deferred("riskmap", "run"))
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # a bare `sting-sim` lists the commands
        parser.print_help()
        return 0
    try:
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
        return code
    except InputError as exc:
        print(f"sting-sim: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before any work was kept (montecarlo keeps its finished runs itself)
        print("sting-sim: interrupted", file=sys.stderr)
        return INTERRUPTED_EXIT
    except ImportError as exc:
        if not caused_by_ctrl_c(exc):
            raise
        print("sting-sim: interrupted", file=sys.stderr)
        return INTERRUPTED_EXIT
    except BrokenPipeError:  # stdout piped into `head`: the files are written, the rest is unread
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so that exit does not fail again
        return BROKEN_PIPE_EXIT


def caused_by_ctrl_c(exc: BaseException) -> bool:
    """Whether `exc` comes of a KeyboardInterrupt: a Ctrl-C during the initialisation of a
    pybind11 module (pydrake's, imported by a command on first use) surfaces as "ImportError:
    initialization failed" caused by it."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def run() -> None:
    """The `sting-sim` command (console script and `python -m sting_sim.cli`): main(), exiting
    with its code. After Ctrl-C the exit is os._exit(130), once the streams are flushed: CPython
    ends a process by SIGINT at exit (status -2, not 130) when a Ctrl-C ever interrupted code run
    through PyRun_String, as pybind11's py::exec in pydrake's set-up is, even one caught and
    handled here."""
    code = main()
    if code == INTERRUPTED_EXIT:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def one_line(message: str, limit: int = 2000) -> str:
    """The message on one line (newlines in a file name or value shown as \\n), at most `limit` characters."""
    text = message.replace("\r", "\\r").replace("\n", "\\n")
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


if __name__ == "__main__":
    run()
