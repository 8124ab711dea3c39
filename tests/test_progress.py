"""The progress protocol: what plan() reports, in order, and the CLI's rendering of it."""

import io

import formation4d as f4d
from formation4d.cli.progress import ProgressPrinter
from formation4d.progress import Progress, emit, reporting


def test_plan_reports_each_stage_and_step_in_order():
    forms = [f4d.grid(9, 3.0), f4d.circle(9, 6.0, altitude_m=10.0), f4d.grid(9, 3.0)]
    seen = []
    f4d.plan(forms, 2.0, progress=seen.append)
    steps = [(e.stage, e.step) for e in seen]
    assert steps == [
        (1, "assignment"),
        (1, "avoidance"),
        (1, "done"),
        (2, "assignment"),
        (2, "avoidance"),
        (2, "done"),
        (None, "time law"),
        (None, "time law"),
        (None, "verification"),
    ]
    assert all(isinstance(e, Progress) for e in seen)
    assert [e.stages for e in seen[:6]] == [2] * 6
    assert [(e.done, e.total) for e in seen if e.step == "time law"] == [(0, 2), (1, 2)]
    # the finished-stage line is what plan() has always reported
    assert str(seen[2]).startswith("stage 1: ") and " layer(s), " in str(seen[2])


def test_emit_outside_a_run_reports_nothing_and_runs_do_not_leak():
    emit("assignment")  # no callable installed: nothing happens
    seen = []
    with reporting(seen.append):
        emit("verification", 1, 3, "x")
    emit("verification")
    assert seen == [Progress("verification", None, None, 1, 3, "x")]
    assert str(seen[0]) == "plan: verification 1/3 (x)"


def test_printer_prints_one_line_per_step_and_a_bar_for_counted_steps():
    out = io.StringIO()
    pr = ProgressPrinter(out)
    for e in (
        Progress("assignment", 1, 2),
        Progress("assignment", 1, 2),
        Progress("avoidance", 1, 2),
        Progress("time law", None, None, 0, 2),
        Progress("time law", None, None, 1, 2),
    ):
        pr(e)
    pr.close()
    text = out.getvalue()
    assert text.count("stage 1/2: assignment\n") == 1 and "stage 1/2: avoidance\n" in text
    assert "plan: time law" in text  # the tqdm bar's description
    assert "1/2" in text  # the bar advanced to the last event's count
