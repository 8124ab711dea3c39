"""``formation4d compare-methods ... --out DIR``: paper, layers and stagger on the same inputs (table + CSV)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from ..files import write_outputs
from ..settings import resolve
from .args import add_limits, add_setting, load_inputs, resolve_settings

__all__ = ["add_parser", "cmd_compare_methods", "method_table"]


def add_parser(subparsers):
    c = subparsers.add_parser(
        "compare-methods", help="compare paper, layers and stagger on the same inputs (table + CSV)"
    )
    c.add_argument("inputs", nargs="+", metavar="F.csv|SCENARIO.toml")
    add_limits(c)
    add_setting(c, "cost")
    add_setting(c, "layer_spacing_m")
    c.add_argument("--out", required=True, metavar="DIR", help="writes DIR/method_comparison.csv and .md")
    c.set_defaults(func=cmd_compare_methods)
    return c


def method_table(rows, fmt="text") -> str:
    """The compare-methods table as aligned text or Markdown."""
    head = [
        "stage",
        "method",
        "safe",
        "layers",
        "max rising",
        "extra dist (m)",
        "duration (s)",
        "bound (s)",
        "x bound",
        "min sep (m)",
        "plan time (ms)",
    ]
    body = []
    for r in rows:
        if not r.planned:
            body.append([str(r.stage), r.method, "no plan", "-", "-", "-", "-", f"{r.bound_s:.2f}", "-", "-", "-"])
            continue
        body.append(
            [
                str(r.stage),
                r.method,
                "yes" if r.safe else "NO",
                str(r.layers_used),
                str(r.max_rising),
                f"{r.extra_distance_m:.1f}",
                f"{r.duration_s:.2f}",
                f"{r.bound_s:.2f}",
                f"{r.makespan_over_bound:.2f}",
                f"{r.min_separation_m:.3f}",
                f"{r.planning_time_s * 1000:.1f}",
            ]
        )
    if fmt == "md":
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines) + "\n"
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    return "\n".join("  ".join(x.rjust(w) for x, w in zip(line, widths)) for line in [head] + body) + "\n"


def cmd_compare_methods(args) -> int:
    from ..compare import MethodStageRow, compare_methods

    forms, names, settings, _, _ = load_inputs(args.inputs)
    s = resolve(**{k: v for k, v in resolve_settings(args, settings).items() if k != "formation_holds"})
    rows = compare_methods(forms, s.limits, cost=s.planner.cost, names=names)
    print(method_table(rows), end="")
    fields = list(MethodStageRow.__dataclass_fields__)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(fields)
    for r in rows:
        writer.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in (getattr(r, f) for f in fields)])
    write_outputs(
        Path(args.out), {"method_comparison.csv": buf.getvalue(), "method_comparison.md": method_table(rows, "md")}
    )
    return 0
