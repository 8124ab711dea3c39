"""Property-based: random feasible scenarios always give verified plans with the default method."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formation4d as f4d
from formation4d.verify import verify

SAFE = 2.0


def _formation(rng, n, planar, width):
    """n slots at least SAFE apart, in a square (planar, z = 10) or a box, by rejection."""
    pts = []
    while len(pts) < n:
        p = rng.uniform([0, 0, 10], [width, width, 10 if planar else 10 + width / 2])
        if all(np.linalg.norm(p - q) >= SAFE for q in pts):
            pts.append(p)
    return np.array(pts)


@st.composite
def scenarios(draw):
    n = draw(st.integers(2, 40))
    stages = draw(st.integers(1, 3))
    planar = draw(st.booleans())
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    width = SAFE * np.sqrt(n) * 2.5
    return planar, [_formation(rng, n, planar, width) for _ in range(stages + 1)]


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_default_plan_always_verifies(case):
    planar, forms = case
    plan = f4d.plan(forms, SAFE)  # default: layers method, squared cost
    rep = verify(
        plan.waypoints,
        safe_distance_m=SAFE,
        formations=forms,
        speed_mps=plan.limits.speed_mps,
        climb_speed_mps=plan.limits.climb_speed_mps,
    )
    assert rep.ok, rep.summary()
    assert rep.separation.min_distance_m >= SAFE - 1e-6
    # every UAV reaches its slot of every formation at the stage instant
    for s in plan.stages:
        t_end = s.end_time_s
        slots = forms[s.index][s.assignment.slot_of_uav]
        for i, (t, p) in enumerate(plan.waypoints):
            k = np.searchsorted(t, t_end)
            assert t[k] == t_end and np.allclose(p[k], slots[i], atol=1e-9)
    if planar:  # the paper's method is safe by construction on planar formations (avoidance/paper.py, note 5)
        paper = f4d.plan(forms, SAFE, method="paper", cost="squared")
        assert paper.report.ok
        for ours, theirs in zip(plan.stages, paper.stages):
            assert ours.layers_used <= theirs.layers_used
            assert int(ours.rising.max()) <= int(theirs.rising.max())
