"""The `sting-sim` command. Each subcommand imports only what it needs (Drake only to simulate)."""

import argparse
import sys
from pathlib import Path

from planner.errors import InputError
from sting_sim.cli_args import parse_floats


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit code 2 (its default prints the usage as well)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _cmd_spiral(args) -> int:
    from sting_sim import spiral_cmd

    if args.batch:
        if args.start or args.goal:
            raise InputError("--batch cannot be combined with --start/--goal")
        return spiral_cmd.run_batch(Path(args.batch), Path(args.out) if args.out else None)
    if not (args.start and args.goal):
        raise InputError("spiral needs --start and --goal, or --batch FILE")
    start = parse_floats(args.start, 4, "--start")
    goal = parse_floats(args.goal, 4, "--goal")
    return spiral_cmd.run_single(start, goal, args.json)


def _cmd_riskmap(args) -> int:
    from sting_sim import atlas

    return atlas.run(args.mni_y, Path(args.out))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sting-sim", description=(
        "Plan and simulate STING probe paths. Units: mm, rad, 1/mm; world frame: origin at the map's "
        "bottom-left corner, x right, y up, heading counter-clockwise from +x. Negative numbers "
        "need '=': --start=-5,3,0,0."))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("spiral", help="solve a cubic curvature spiral between two postures",
                       description="Solve kappa(s) = k0 + a s + b s^2 + c s^3 meeting both end postures.")
    p.add_argument("--start", metavar="X,Y,THETA,KAPPA", help="start posture (mm, mm, rad, 1/mm)")
    p.add_argument("--goal", metavar="X,Y,THETA,KAPPA", help="goal posture (mm, mm, rad, 1/mm)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--batch", metavar="IN.json", help='JSON list of {"start": [...], "goal": [...]}')
    p.add_argument("--out", metavar="OUT.json", help="with --batch: write results here instead of stdout")
    p.set_defaults(func=_cmd_spiral)

    p = sub.add_parser("riskmap", help="build a risk map from an MNI152 coronal slice (atlas extra)",
                       description="Build a six-level risk map from the MNI ICBM152 2009a template "
                                   "bundled with nilearn (pip install -e '.[atlas]').")
    p.add_argument("--mni-y", type=float, required=True, metavar="Y", help="coronal slice, MNI y [mm]")
    p.add_argument("--out", required=True, metavar="PNG", help="output PNG (a .toml sidecar is written beside it)")
    p.set_defaults(func=_cmd_riskmap)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as exc:
        print(f"sting-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
