"""``formation4d verify trajectories.csv --safe-distance M``: the exact check, independently of the planner."""

from __future__ import annotations

from ..files import read_trajectories
from ..formations import check_formation, from_csv
from ..verify import verify_waypoints
from .args import add_limits

__all__ = ["add_parser", "cmd_verify"]


def add_parser(subparsers):
    v = subparsers.add_parser("verify", help="verify a trajectories.csv exactly, independently of the planner")
    v.add_argument("trajectories", metavar="trajectories.csv")
    add_limits(v, required_safe=True)
    v.add_argument("--formation", action="append", default=[], metavar="F.csv",
                   help="a formation that must be formed at one instant (repeat, in order)")
    v.set_defaults(func=cmd_verify)
    return v


def cmd_verify(args) -> int:
    wps = read_trajectories(args.trajectories)
    forms = [check_formation(from_csv(f), len(wps), 0.0, f) for f in args.formation]
    report = verify_waypoints([w[0] for w in wps], [w[1] for w in wps], args.safe_distance, formations=forms,
                              speed_mps=args.speed, climb_speed_mps=args.climb_speed)
    print(report.summary())
    print("VERIFIED" if report.ok else "FAILED")
    return 0 if report.ok else 1
