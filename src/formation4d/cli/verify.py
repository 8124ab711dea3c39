"""``formation4d verify trajectories.csv --safe-distance M``: the exact check, independently of the planner."""

from __future__ import annotations

from ..errors import InputError
from ..files import SEGMENT_HEADER, read_segments, read_trajectories
from ..formations import check_formation, from_csv
from ..verify import DynamicLimits, verify_trajectory, verify_waypoints
from .args import add_limits

__all__ = ["add_parser", "cmd_verify"]


def add_parser(subparsers):
    v = subparsers.add_parser(
        "verify", help="verify a trajectories.csv or segments.csv exactly, independently of the planner"
    )
    v.add_argument(
        "trajectories",
        metavar="trajectories.csv|segments.csv",
        help="straight lines between rows (trajectories.csv) or the exact polynomial segments "
        "(segments.csv: also checks accelerations and that velocity is continuous)",
    )
    add_limits(v, required_safe=True, checking=True)
    v.add_argument(
        "--formation",
        action="append",
        default=[],
        metavar="F.csv",
        help="a formation that must be formed at one instant (repeat, in order)",
    )
    v.set_defaults(func=cmd_verify)
    return v


def _is_segments(path) -> bool:
    try:
        with open(path, encoding="utf-8-sig") as f:
            return f.readline().strip().replace(" ", "") == ",".join(SEGMENT_HEADER)
    except OSError:
        return False  # the reader reports it


def cmd_verify(args) -> int:
    if _is_segments(args.trajectories):
        traj = read_segments(args.trajectories)
        forms = [check_formation(from_csv(f), None, 0.0, f) for f in args.formation]
        limits = DynamicLimits(
            args.speed_mps, args.climb_speed_mps, args.accel_mps2, args.climb_accel_mps2, args.jerk_mps3
        )
        report = verify_trajectory(traj, args.safe_distance_m, forms, limits, args.vertical_safe_distance_m)
    else:
        if args.accel_mps2 is not None or args.climb_accel_mps2 is not None or args.jerk_mps3 is not None:
            raise InputError(
                f"{args.trajectories}: acceleration and jerk limits are checked on segments.csv "
                "(the exact motion), not on straight lines between rows"
            )
        wps = read_trajectories(args.trajectories)
        forms = [check_formation(from_csv(f), None, 0.0, f) for f in args.formation]
        report = verify_waypoints(
            [w[0] for w in wps],
            [w[1] for w in wps],
            args.safe_distance_m,
            formations=forms,
            speed_mps=args.speed_mps,
            climb_speed_mps=args.climb_speed_mps,
            vertical_safe_distance_m=args.vertical_safe_distance_m,
        )
    print(report.summary())
    print("VERIFIED" if report.ok else "FAILED")
    return 0 if report.ok else 1
