"""A large plan's assignments run ahead of the avoidance in a thread of their own (plan._assigned_ahead): the same
plan as in turn, the events attributed to their stages, errors raised where they were, no thread left behind."""

import importlib
import threading

import numpy as np
import pytest

import formation4d as f4d
from formation4d.errors import InputError, UnsafePlanError

plan_module = importlib.import_module("formation4d.plan")


def _forms():
    return [
        f4d.grid(36, 3.0),
        f4d.circle(36, 14.0, altitude_m=10.0),
        f4d.sphere(36, 9.0, altitude_m=25.0),
        f4d.grid(36, 3.0, center_m=(1.5, 0.0)),
    ]


def _threads_named(name):
    return [t for t in threading.enumerate() if t.name == name]


@pytest.fixture
def spy(monkeypatch):
    """Every assignment's stage and thread, in call order."""
    calls = []
    real = plan_module.assign

    def assign(*args, **kwargs):
        calls.append(threading.current_thread().name)
        return real(*args, **kwargs)

    monkeypatch.setattr(plan_module, "assign", assign)
    return calls


def test_ahead_plans_what_in_turn_plans(monkeypatch, spy):
    in_turn = f4d.plan(_forms(), 2.0)
    assert spy == ["MainThread"] * 3  # 36 UAVs: below PIPELINE_MIN_UAVS, in turn
    spy.clear()
    monkeypatch.setattr(plan_module, "PIPELINE_MIN_UAVS", 1)
    seen = []
    ahead = f4d.plan(_forms(), 2.0, progress=seen.append)
    assert spy == ["formation4d-assign"] * 3
    assert not _threads_named("formation4d-assign")
    for a, b in zip(in_turn.stages, ahead.stages, strict=True):
        assert np.array_equal(a.assignment.slot_of_uav, b.assignment.slot_of_uav)
        assert np.array_equal(a.motion.positions_m, b.motion.positions_m)
        assert (a.start_time_s, a.end_time_s, a.bound) == (b.start_time_s, b.end_time_s, b.bound)
    assert ahead.report.separation.min_distance_m == in_turn.report.separation.min_distance_m
    # each stage's events carry its own stage, its assignment before its avoidance, the stages' ends in order
    per_stage = {k: [e.step for e in seen if e.stage == k] for k in (1, 2, 3)}
    assert all(steps[0] == "assignment" and steps[-1] == "done" for steps in per_stage.values())
    assert all(steps.index("assignment") < steps.index("avoidance") for steps in per_stage.values())
    assert [e.stage for e in seen if e.step == "done"] == [1, 2, 3]
    assert [e.stages for e in seen if e.stage] == [3] * len([e for e in seen if e.stage])


def test_an_assignment_error_ahead_is_raised_at_its_stage(monkeypatch):
    monkeypatch.setattr(plan_module, "PIPELINE_MIN_UAVS", 1)
    real_assign, real_legs, assigned, avoided = plan_module.assign, plan_module.with_ground_legs, [], []

    def assign(*args, **kwargs):
        assigned.append(1)
        if len(assigned) == 2:
            raise InputError("stage 2: broken on purpose")
        return real_assign(*args, **kwargs)

    def legs(*args, **kwargs):
        avoided.append(1)
        return real_legs(*args, **kwargs)

    monkeypatch.setattr(plan_module, "assign", assign)
    monkeypatch.setattr(plan_module, "with_ground_legs", legs)
    with pytest.raises(InputError, match=r"^stage 2: broken on purpose$"):
        f4d.plan(_forms(), 2.0)
    assert avoided == [1]  # stage 1 was avoided first: the error comes at stage 2, as in turn
    assert not _threads_named("formation4d-assign")


def test_an_avoidance_error_stops_the_assignments_ahead(monkeypatch, spy):
    monkeypatch.setattr(plan_module, "PIPELINE_MIN_UAVS", 1)

    def legs(*args, **kwargs):
        raise UnsafePlanError("blocked on purpose")

    monkeypatch.setattr(plan_module, "with_ground_legs", legs)
    with pytest.raises(UnsafePlanError, match=r"stage 1: blocked on purpose$"):
        f4d.plan(_forms(), 2.0)
    assert not _threads_named("formation4d-assign")  # waited for, not left running
    assert 1 <= len(spy) <= 3
