"""Piecewise-polynomial trajectories: the exact verifier against dense time sampling, the dynamics check, and
segments.csv read back."""

import itertools

import numpy as np
import pytest

import formation4d as f4d
from formation4d.cli import main
from formation4d.errors import InputError
from formation4d.files import read_segments, segments_csv
from formation4d.geometry import poly_closest_approach
from formation4d.trajectory import (
    RaggedTrajectory,
    Trajectory,
    from_segments,
    from_timeline,
    per_uav_segments,
    taylor_shift,
    uav_rows,
)
from formation4d.verify import check_dynamics, min_separation, min_separation_trajectory, scaled_trajectory


def _random_trajectory(rng, n, pieces, spread=6.0, scale=(1.0, 0.5, 0.2)):
    """Continuous (in position) random cubic motion on shared breakpoints."""
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 2.0, pieces))])
    c = np.zeros((n, pieces, 4, 3))
    start = rng.uniform(-spread, spread, (n, 3))
    for k in range(pieces):
        c[:, k, 0] = start if k == 0 else taylor_shift(c[:, k - 1], t[k] - t[k - 1])[:, 0]
        for d in range(1, 4):
            c[:, k, d] = rng.normal(size=(n, 3)) * scale[d - 1]
    return Trajectory(t, c)


def _dense_min(traj, samples=20001):
    """The smallest distance of any pair at ``samples`` evenly spaced instants (pairs taken a few at a time: a
    40-UAV fleet's 780 pairs at once would be 370 MB)."""
    ts = np.linspace(traj.times_s[0], traj.times_s[-1], samples)
    p = traj.positions_at(ts)
    i, j = np.triu_indices(traj.n_uavs, 1)
    best = (np.inf, None, None)
    for c in range(0, len(i), 32):
        a, b = i[c : c + 32], j[c : c + 32]
        d2 = np.einsum("pkd,pkd->pk", p[a] - p[b], p[a] - p[b])
        k = np.unravel_index(np.argmin(d2), d2.shape)
        if d2[k] < best[0]:
            best = (float(d2[k]), (int(a[k[0]]) + 1, int(b[k[0]]) + 1), float(ts[k[1]]))
    return float(np.sqrt(best[0])), best[1], best[2]


@pytest.mark.parametrize("seed", range(8))
def test_exact_minimum_matches_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    traj = _random_trajectory(rng, int(rng.integers(6, 14)), int(rng.integers(1, 5)))
    res = min_separation_trajectory(traj, 1.5)
    d, pair, t = _dense_min(traj)
    assert res.min_distance_m <= d + 1e-12  # never above a sampled distance
    assert d - res.min_distance_m < 1e-3  # and sampling gets arbitrarily close
    assert res.pair == pair
    # the reported instant really has that distance
    p = traj.positions_at([res.t_s])[:, 0]
    assert abs(np.linalg.norm(p[pair[0] - 1] - p[pair[1] - 1]) - res.min_distance_m) < 1e-9
    # every pair closer than the safe distance is counted
    ts = np.linspace(traj.times_s[0], traj.times_s[-1], 20001)
    pos = traj.positions_at(ts)
    close = sum(
        1
        for a, b in itertools.combinations(range(traj.n_uavs), 2)
        if np.linalg.norm(pos[a] - pos[b], axis=1).min() < 1.5 - 1e-6
    )
    assert res.violations >= close
    assert res.violations - close <= 1  # a pair within sampling resolution of the boundary at most


def test_degenerate_motions():
    # two UAVs meet exactly at t = 1 (distance 0), a third and a fourth fly in formation 3 m apart, a fifth hovers
    c = np.zeros((5, 1, 4, 3))
    c[0, 0, 0], c[0, 0, 2] = (-1.0, 10, 0), (1.0, 0, 0)  # x = -1 + t^2: 0 at t = 1
    c[1, 0, 0], c[1, 0, 1] = (1.0, 10, 0), (-1.0, 0, 0)  # x = 1 - t: 0 at t = 1
    c[2, 0, 0], c[2, 0, 2], c[2, 0, 3] = (0.0, 0, 0), (0.5, 0.2, 0), (0.1, 0, 0.3)
    c[3] = c[2]
    c[3, 0, 0] = (3.0, 0, 0)
    c[4, 0, 0] = (40.0, 40, 40)
    traj = Trajectory(np.array([0.0, 2.0]), c)
    res = min_separation_trajectory(traj, 2.0)
    assert res.min_distance_m < 1e-9 and res.pair == (1, 2) and abs(res.t_s - 1.0) < 1e-6
    assert res.violations == 1
    r34 = poly_closest_approach(c[2:3, 0] - c[3:4, 0], 2.0)[0]
    assert abs(r34[0] - 3.0) < 1e-12  # constant relative motion
    # a single instant (no motion) and one UAV
    hover = np.zeros_like(c)
    hover[:, :, 0] = c[:, :, 0]
    still = Trajectory(np.array([0.0, 0.0]), hover)
    assert min_separation_trajectory(still, 2.0).violations == 0
    assert min_separation_trajectory(Trajectory(np.array([0.0, 1.0]), c[:1]), 2.0).pair == (0, 0)


def test_linear_trajectories_agree_with_the_linear_verifier():
    rng = np.random.default_rng(3)
    t = np.array([0.0, 1.0, 2.5, 4.0])
    p = rng.uniform(-5, 5, (25, 4, 3))
    a = min_separation(t, p, 2.0)
    b = min_separation_trajectory(from_timeline(t, p), 2.0)
    assert abs(a.min_distance_m - b.min_distance_m) < 1e-12 and a.pair == b.pair and a.violations == b.violations


@pytest.mark.parametrize("seed", range(4))
def test_dynamics_check_matches_dense_sampling(seed):
    rng = np.random.default_rng(10 + seed)
    traj = _random_trajectory(rng, 5, 3)
    chk = check_dynamics(traj, speed_mps=100.0, climb_speed_mps=100.0, accel_mps2=100.0, climb_accel_mps2=100.0)
    ts = np.linspace(traj.times_s[0], traj.times_s[-1] - 1e-12, 40001)
    v = traj.derivative_at(ts, 1)
    a = traj.derivative_at(ts, 2)
    assert 0 <= chk.max_speed_mps - np.linalg.norm(v[..., :2], axis=2).max() < 1e-3
    assert 0 <= chk.max_climb_speed_mps - np.abs(v[..., 2]).max() < 1e-3
    assert 0 <= chk.max_accel_mps2 - np.linalg.norm(a[..., :2], axis=2).max() < 1e-2
    assert 0 <= chk.max_climb_accel_mps2 - np.abs(a[..., 2]).max() < 1e-2
    assert chk.max_velocity_jump_mps > 0  # random pieces do not join smoothly, nor start at rest
    assert not chk.ok and "velocity jumps by" in chk.worst
    tight = check_dynamics(traj, speed_mps=0.1)
    assert not tight.ok and tight.worst.startswith("UAV ") and "horizontal speed" in tight.worst


def test_segments_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(5)
    traj = _random_trajectory(rng, 4, 3)
    path = tmp_path / "segments.csv"
    path.write_text(segments_csv(traj))
    back = read_segments(path)
    assert np.array_equal(back.times_s, traj.times_s)
    assert np.array_equal(back.coeffs, traj.coeffs)  # round-trip number formatting: bit for bit


def test_per_uav_breakpoints_merge_onto_one_grid():
    # UAV 1: one cubic over [0, 3]; UAV 2: two pieces [0, 1], [1, 2], then holds
    c1 = np.array([[[0, 0, 0], [1, 0, 0], [0.5, 0, 0], [-0.1, 0, 0]]], float)
    c2a = np.array([[[5, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]]], float)
    c2b = taylor_shift(c2a, 1.0)
    c2b[:, 2] = (0, 0.3, 0)
    traj = from_segments(
        [
            (np.array([0.0]), np.array([3.0]), c1),
            (np.array([0.0, 1.0]), np.array([1.0, 2.0]), np.concatenate([c2a, c2b])),
        ]
    )
    assert traj.times_s.tolist() == [0.0, 1.0, 2.0, 3.0]
    ts = np.linspace(0, 3, 301)
    ref1 = c1[0, 0] + ts[:, None] * c1[0, 1] + ts[:, None] ** 2 * c1[0, 2] + ts[:, None] ** 3 * c1[0, 3]
    assert np.abs(traj.positions_at(ts)[0] - ref1).max() < 1e-12
    end2 = traj.positions_at([2.0])[1, 0]
    assert np.abs(traj.positions_at([2.5, 3.0])[1] - end2).max() < 1e-12  # holds after its last segment
    seg = per_uav_segments(traj)
    assert len(seg[0][0]) == 1 and len(seg[1][0]) == 3  # UAV 1 merged back to one piece; UAV 2's hold kept


def test_a_ragged_trajectory_is_the_shared_one_on_each_uavs_own_breakpoints():
    rng = np.random.default_rng(11)
    traj = _random_trajectory(rng, 5, 7)
    segs = per_uav_segments(traj)
    ragged = RaggedTrajectory.of_segments(segs)
    assert ragged.n_uavs == 5 and (ragged.start_s, ragged.end_s) == (traj.times_s[0], traj.times_s[-1])
    assert [r.n_pieces for r in ragged.rows] == [len(s[0]) for s in segs]
    t = np.linspace(traj.times_s[0] - 1.0, traj.times_s[-1] + 1.0, 997)  # held before and after, too
    assert np.abs(ragged.positions_at(t) - traj.positions_at(t)).max() < 1e-12
    back = ragged.shared()
    assert np.array_equal(back.times_s, traj.times_s) and np.abs(back.coeffs - traj.coeffs).max() < 1e-12
    two = ragged.select([3, 1])
    assert np.abs(two.positions_at(t) - traj.positions_at(t)[[3, 1]]).max() < 1e-12
    tall = scaled_trajectory(ragged, 2.0).positions_at(t)
    assert np.abs(tall[..., 2] - 2.0 * traj.positions_at(t)[..., 2]).max() < 1e-12
    rows = uav_rows(traj)
    assert len(rows) == 5 and all(np.shares_memory(r.coeffs, traj.coeffs) for r in rows)  # views, no copy
    assert uav_rows(ragged) is ragged.rows
    # two UAVs on different breakpoints: each row keeps its own, the shared form their union
    hold = np.zeros((1, 4, 3))
    line = np.zeros((2, 4, 3))
    line[:, 1, 0] = 1.0
    line[1, 0, 0] = 0.5
    own = RaggedTrajectory.of_segments(
        [(np.array([0.0]), np.array([2.0]), hold), (np.array([0.5, 1.0]), np.array([1.0, 1.5]), line)]
    )
    assert [r.n_pieces for r in own.rows] == [1, 2] and own.shared().times_s.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]


def test_derivatives_gathered_or_walked_piece_by_piece_are_the_same(monkeypatch):
    import formation4d.trajectory as tmod

    rng = np.random.default_rng(12)
    traj = _random_trajectory(rng, 3, 9)
    t = np.concatenate([traj.times_s, np.linspace(traj.times_s[0] - 0.5, traj.times_s[-1] + 0.5, 301)])
    gathered = [traj.derivative_at(t, d) for d in (0, 1, 2)]
    monkeypatch.setattr(tmod, "_GATHER_CELLS", 0)
    walked = [traj.derivative_at(t, d) for d in (0, 1, 2)]
    assert all(np.array_equal(a, b) for a, b in zip(gathered, walked))  # bit for bit


@pytest.mark.parametrize("seed", range(4))
def test_dynamics_checked_compiled_or_in_numpy_are_the_same(monkeypatch, seed):
    """check_dynamics through the numba kernel (:mod:`formation4d.verify._dynamics_kernels`) and in numpy: the
    same figures and the same worst violation, on pieces that are cubic (the speed quadratic: roots in numpy
    either way), quadratic (speed linear), linear, at rest, and moving only horizontally or only vertically;
    and the kernel's arrays are the numpy expressions' bit for bit."""
    import importlib

    from formation4d.verify._dynamics_kernels import piece_extremes

    dmod = importlib.import_module("formation4d.verify.dynamics")

    rng = np.random.default_rng(20 + seed)
    traj = _random_trajectory(rng, 30, 6)
    c = traj.coeffs.copy()
    c[:6, :, 3] = 0.0  # quadratic position: trapezoidal speed
    c[6:10, :, 2:] = 0.0  # linear
    c[10:13, :, 1:] = 0.0  # at rest
    c[13:16, :, 1:, 2] = 0.0  # horizontal only
    c[16:19, :, 1:, :2] = 0.0  # vertical only
    c[19:22, 2:4, 3, :2] = 0.0  # cubic vertically, quadratic horizontally
    traj = Trajectory(traj.times_s, c)
    for limits in ((100.0, 100.0, 100.0, 100.0, 1000.0), (0.5, 100.0, None, None, None), (None, 0.2, 1.0, 0.5, 0.5)):
        monkeypatch.setattr(dmod, "COMPILED_DYNAMICS_MIN_ROWS", 1)
        fast = dmod.check_dynamics(traj, *limits)
        monkeypatch.setattr(dmod, "COMPILED_DYNAMICS_MIN_ROWS", 10**18)
        slow = dmod.check_dynamics(traj, *limits)
        assert fast == slow and not slow.ok
    n, k = traj.n_uavs, traj.n_pieces
    vh, vh_at, vz, vz_at, ah, az, jerk, jumps, curved_h, curved_z = piece_extremes(c, traj.durations_s)
    h = np.broadcast_to(traj.durations_s, (n, k)).reshape(-1)
    cc = c.reshape(n * k, 4, 3)
    a_end = 2 * cc[:, 2] + 6 * cc[:, 3] * h[:, None]
    assert (
        ah.tobytes()
        == np.maximum(np.linalg.norm(2 * cc[:, 2, :2], axis=1), np.linalg.norm(a_end[:, :2], axis=1)).tobytes()
    )
    assert az.tobytes() == np.maximum(np.abs(2 * cc[:, 2, 2]), np.abs(a_end[:, 2])).tobytes()
    assert jerk.tobytes() == np.linalg.norm(6 * cc[:, 3], axis=1).tobytes()
    assert np.array_equal(curved_h, (cc[:, 3, :2] != 0).any(axis=1)) and np.array_equal(curved_z, cc[:, 3, 2] != 0)
    assert curved_h.any() and (~curved_h).any() and curved_z.any() and (~curved_z).any()
    straight = np.flatnonzero(~curved_h)
    want, want_at = dmod._max_norm_quadratic(
        cc[straight, 1, :2], 2 * cc[straight, 2, :2], 3 * cc[straight, 3, :2], h[straight]
    )
    assert vh[straight].tobytes() == want.tobytes() and vh_at[straight].tobytes() == want_at.tobytes()
    straight = np.flatnonzero(~curved_z)
    want, want_at = dmod._max_norm_quadratic(
        cc[straight, 1, 2:], 2 * cc[straight, 2, 2:], 3 * cc[straight, 3, 2:], h[straight]
    )
    assert vz[straight].tobytes() == want.tobytes() and vz_at[straight].tobytes() == want_at.tobytes()
    hk = traj.durations_s[None, :, None]
    v_left = c[:, :, 1] + 2 * c[:, :, 2] * hk + 3 * c[:, :, 3] * hk**2
    zero = np.zeros((n, 1, 3))
    want = np.linalg.norm(np.concatenate([c[:, :, 1], zero], axis=1) - np.concatenate([zero, v_left], axis=1), axis=2)
    assert jumps.tobytes() == want.tobytes()


@pytest.mark.parametrize("seed", range(4))
def test_rows_sampled_compiled_or_in_numpy_are_the_same(monkeypatch, seed):
    """sample_rows through the numba kernel (:mod:`formation4d._rows_kernels`) and through positions_at and
    uav_waypoints: the same rows bit for bit, with UAVs at rest (rows thinned away), cruising at constant
    speed, a zero-length piece (a 0 s hold), kept instants and instants past the last breakpoint's round-off."""
    import formation4d.trajectory as tmod

    rng = np.random.default_rng(seed)
    traj = _random_trajectory(rng, 40, 7)
    c = traj.coeffs.copy()
    c[:5, :, 1:] = 0.0  # at rest
    c[5:10, :, 2:] = 0.0  # constant speed (continuous in position: each piece from where the last ended)
    for k in range(1, traj.n_pieces):
        c[5:10, k, 0] = c[5:10, k - 1, 0] + c[5:10, k - 1, 1] * (traj.times_s[k] - traj.times_s[k - 1])
        c[5:10, k, 1] = c[5:10, 0, 1]
    times = traj.times_s.copy()
    times[4:] -= times[4] - times[3]  # piece 3 of length zero
    traj = Trajectory(times, c)
    keep = [float(times[2]), float(times[5]) + 0.01, float(times[-1])]
    monkeypatch.setattr(tmod, "COMPILED_ROWS_MIN_CELLS", 1)
    fast = tmod.sample_rows(traj, 0.01, keep_times=keep)
    monkeypatch.setattr(tmod, "COMPILED_ROWS_MIN_CELLS", 10**18)
    slow = tmod.sample_rows(traj, 0.01, keep_times=keep)
    assert len(fast) == len(slow) == traj.n_uavs
    assert any(len(a[0]) < len(b[0]) for a, b in zip(slow[:5], slow[20:]))  # some rows are thinned
    for (ft, fp), (st, sp) in zip(fast, slow):
        assert ft.tobytes() == st.tobytes() and fp.tobytes() == sp.tobytes() and fp.shape == sp.shape


@pytest.mark.parametrize(
    "text, message",
    [
        ("uav,t_s,x_m\n1,0,0\n", "expected the header uav,t0_s,t1_s,x0,"),
        ("{h}\n1,0,1,a" + ",0" * 11 + "\n", "line 2 column x0: not a number ('a')"),
        (
            "{h}\n1,0,1" + ",0" * 12 + "\n1,1.5,2" + ",0" * 12 + "\n",
            "line 3: UAV 1 segment starts at 1.5 s, not where the previous one ends (1 s)",
        ),
        ("{h}\n1,0,1,0,1" + ",0" * 10 + "\n1,1,2" + ",0" * 12 + "\n", "line 3: UAV 1 jumps 1.000 m between segments"),
        ("{h}\n2,0,1" + ",0" * 12 + "\n", "UAVs must be numbered 1..1, missing UAV 1"),
        ("{h}\n1,1,1" + ",0" * 12 + "\n", "line 2: t1_s must be after t0_s"),
        ("{h}\n1,0,1,inf" + ",0" * 11 + "\n", "line 2 column x0: not a finite number ('inf')"),
    ],
)
def test_bad_segments_files_are_refused(tmp_path, text, message):
    from formation4d.files import SEGMENT_HEADER

    path = tmp_path / "segments.csv"
    path.write_text(text.replace("{h}", ",".join(SEGMENT_HEADER)))
    with pytest.raises(InputError) as exc:
        read_segments(path)
    assert str(exc.value).startswith(f"{path}: ") and message in str(exc.value)


def test_verify_command_reads_segments(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["demo", "--no-figures", "--out", str(out)]) == 0
    capsys.readouterr()
    rc = main(
        [
            "verify",
            str(out / "segments.csv"),
            "--safe-distance",
            "5",
            "--speed",
            "5",
            "--climb-speed",
            "2.5",
            "--accel",
            "3",
            "--climb-accel",
            "2",
        ]
    )
    stdout = capsys.readouterr().out
    assert rc == 0 and "VERIFIED" in stdout and "max acceleration 3.000 m/s^2 (limit 3)" in stdout
    rc = main(["verify", str(out / "segments.csv"), "--safe-distance", "5", "--accel", "2.5"])
    stdout = capsys.readouterr().out
    assert rc == 1 and "horizontal acceleration 3.000 m/s^2 > 2.5 m/s^2" in stdout
    rc = main(["verify", str(out / "trajectories.csv"), "--safe-distance", "5", "--accel", "3"])
    assert rc == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            "acceleration and jerk limits are checked on segments.csv (the exact motion), not on straight lines "
            "between rows"
        )
    )


@pytest.mark.parametrize("seed", range(3))
def test_all_pairs_and_broad_phase_agree(seed, monkeypatch):
    """Small fleets are checked pair by pair over whole pieces, large ones through the broad phase: the same
    exact answer either way."""
    import importlib

    v = importlib.import_module("formation4d.verify.polynomial")
    rng = np.random.default_rng(40 + seed)
    traj = _random_trajectory(rng, 20, 5)
    small = v.min_separation_trajectory(traj, 1.5)
    monkeypatch.setattr(v, "ALL_PAIRS_MAX", 0)
    broad = v.min_separation_trajectory(traj, 1.5)
    assert abs(small.min_distance_m - broad.min_distance_m) < 1e-12 and small.pair == broad.pair
    assert small.violations == broad.violations and abs(small.t_s - broad.t_s) < 1e-9


def test_a_stop_and_return_keeps_its_breakpoint():
    """Braking into a slot and accelerating straight back out is one parabola; the stop must stay a segment
    boundary (exports take their waypoints from rest points)."""
    c = np.zeros((1, 2, 4, 3))
    c[0, 0, 0], c[0, 0, 1], c[0, 0, 2] = (0, 0, 0), (0, 0, 2.0), (0, 0, -1.0)  # z = 2t - t^2: at rest at t = 1
    c[0, 1] = taylor_shift(c[:, 0], 1.0)[0]  # the same parabola: z = 1 - tau^2, back down
    traj = Trajectory(np.array([0.0, 1.0, 2.0]), c)
    t0, t1, _ = per_uav_segments(traj)[0]
    assert t0.tolist() == [0.0, 1.0] and t1.tolist() == [1.0, 2.0]
    hover = Trajectory(np.array([0.0, 1.0, 2.0]), np.zeros((1, 2, 4, 3)))
    assert len(per_uav_segments(hover)[0][0]) == 1  # a hover still merges


def test_missions_visit_a_formation_flown_there_and_back(tmp_path):
    """ground grid -> sphere -> the same grid: every UAV's shared profile brakes into its sphere slot and
    accelerates back on one parabola; its mission must still have the sphere slot as a waypoint."""
    import math

    from formation4d.cli import plan_files
    from formation4d.export.source import load_motion, rest_points
    from formation4d.files import write_outputs

    ground = f4d.grid(36, 3.0, altitude_m=0.0)
    r = math.sqrt(36 * 9.0 / (4 * math.pi))
    sphere = f4d.sphere(36, r, altitude_m=r + 10.0)
    pl = f4d.plan([ground, sphere, ground], 2.0)
    write_outputs(tmp_path / "p", plan_files(pl, "bounce", ["g", "s", "g"]))
    rest = rest_points(load_motion(tmp_path / "p").trajectory)
    slot = sphere[pl.stages[0].assignment.slot_of_uav]
    for i, (t, p) in enumerate(rest):
        assert np.min(np.linalg.norm(p - slot[i], axis=1)) < 1e-9


def _shared_trajectory(rng, n, laws, spread=8.0, move=10.0):
    """UAVs on straight lines P + S(t) D with one scalar law S for all: ``laws`` consecutive cubic pieces
    (random coefficients: S rises, falls back, overshoots), every piece continuous in position."""
    P = rng.uniform(-spread, spread, (n, 3))
    D = rng.normal(size=(n, 3)) * move / 3
    D[: n // 10] = 0.0  # some hover throughout
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5, 2.0, laws))])
    c = np.zeros((n, laws, 4, 3))
    s0 = 0.0
    for k in range(laws):
        h = t[k + 1] - t[k]
        sc = np.array([s0, *rng.normal(size=3) / np.array([h, h * h, h**3])])
        c[:, k] = P[:, None, :] * (np.arange(4) == 0)[None, :, None] + sc[None, :, None] * D[:, None, :]
        s0 = float(np.polyval(sc[::-1], h))
    return Trajectory(t, c)


@pytest.mark.parametrize("seed", range(4))
def test_shared_straight_motion_is_checked_exactly(seed, monkeypatch):
    """A run of one shared straight motion is checked as the segment from min S to max S: the same exact
    answer as the piece-by-piece polynomial check (forced by zero margins) and as dense sampling."""
    import importlib

    v = importlib.import_module("formation4d.verify.polynomial")
    monkeypatch.setattr(v, "ALL_PAIRS_MAX", 0)  # the broad-phase branch, where shared runs are used
    rng = np.random.default_rng(70 + seed)
    traj = _shared_trajectory(rng, 40, int(rng.integers(1, 5)))
    runs = v._shared_runs(traj)
    assert [(r.k0, r.k1) for r in runs] == [(0, traj.n_pieces)]  # found from the coefficients alone
    fast = v.min_separation_trajectory(traj, 1.5)
    poly = v.min_separation_trajectory(traj, 1.5, margins_m=np.zeros((traj.n_uavs, traj.n_pieces)))
    assert abs(fast.min_distance_m - poly.min_distance_m) < 1e-9 and fast.pair == poly.pair
    assert fast.violations == poly.violations
    assert {(a, b) for a, b, *_ in fast.violating_pairs} == {(a, b) for a, b, *_ in poly.violating_pairs}
    d, pair, _ = _dense_min(traj)
    assert fast.min_distance_m <= d + 1e-12 and d - fast.min_distance_m < 1e-3
    # the reported instant has the reported distance, and each violation's instant its distance
    p = traj.positions_at([fast.t_s])[:, 0]
    assert abs(np.linalg.norm(p[fast.pair[0] - 1] - p[fast.pair[1] - 1]) - fast.min_distance_m) < 1e-9
    for a, b, dist, t in fast.violating_pairs:
        q = traj.positions_at([t])[:, 0]
        assert abs(np.linalg.norm(q[a - 1] - q[b - 1]) - dist) < 1e-9


def test_shared_runs_split_where_the_motion_is_not_shared(monkeypatch):
    """A piece where the UAVs do not follow one law (two UAVs move along different lines with different time
    laws) is checked on its own, polynomially; the runs around it stay shared, and the answer is still the
    polynomial check's."""
    import importlib

    from formation4d.trajectory import join

    v = importlib.import_module("formation4d.verify.polynomial")
    rng = np.random.default_rng(5)
    a = _shared_trajectory(rng, 30, 2)
    b = _shared_trajectory(rng, 30, 2)
    end = a.positions_at([a.times_s[-1]])[:, 0]
    tc = np.zeros((30, 1, 4, 3))
    tc[:, 0, 0] = end
    tc[0, 0, 1] = [1.0, 0.0, 0.0]  # UAV 1: constant speed along x
    tc[1, 0, 2] = [0.0, 1.0, 0.0]  # UAV 2: accelerating along y
    end2 = taylor_shift(tc[:, 0], 1.0)[:, 0]
    bc = b.coeffs.copy()
    bc[:, :, 0] += (end2 - bc[:, 0, 0])[:, None, :]  # b starts where the odd piece ends
    traj = join([a, Trajectory(np.array([0.0, 1.0]), tc), Trajectory(b.times_s, bc)])
    assert [(r.k0, r.k1) for r in v._shared_runs(traj)] == [(0, 2), (3, 5)]
    monkeypatch.setattr(v, "ALL_PAIRS_MAX", 0)
    fast = v.min_separation_trajectory(traj, 1.5)
    poly = v.min_separation_trajectory(traj, 1.5, margins_m=np.zeros((traj.n_uavs, traj.n_pieces)))
    assert abs(fast.min_distance_m - poly.min_distance_m) < 1e-9 and fast.pair == poly.pair
    assert fast.violations == poly.violations


@pytest.mark.parametrize("off_m", [0.0, 2e-10, 5e-10, 2e-9])
def test_shared_runs_fitted_compiled_or_in_numpy_are_the_same(monkeypatch, off_m):
    """The shared runs' residual bound through the numba kernel (:mod:`formation4d.verify._shared_kernels`) and
    in numpy: the same runs and fitted forms bit for bit, with one UAV off the shared law by less than, about and
    more than ``SHARED_TOL_M`` (the residual is compared with it either way)."""
    import importlib

    from formation4d.trajectory import join

    v = importlib.import_module("formation4d.verify.polynomial")
    rng = np.random.default_rng(7)
    a, b = _shared_trajectory(rng, 40, 3), _shared_trajectory(rng, 40, 2)
    bc = b.coeffs.copy()
    bc[:, :, 0] += (a.positions_at([a.times_s[-1]])[:, 0] - bc[:, 0, 0])[:, None, :]
    bc[3, 1, 2] += off_m * np.array([1.0, -0.5, 0.25])  # UAV 4 off the law in the second piece
    traj = join([a, Trajectory(b.times_s, bc)])

    def runs(threshold):
        monkeypatch.setattr(v, "COMPILED_FIT_MIN_UAVS", threshold)
        return [(r.k0, r.k1, r.P.tobytes(), r.D.tobytes(), r.S.tobytes()) for r in v._shared_runs(traj)]

    assert runs(1) == runs(10**18)


def test_plans_verify_the_same_through_shared_runs(monkeypatch):
    """A planned show (shared time law per phase) verifies to the same figures either way."""
    import importlib

    v = importlib.import_module("formation4d.verify.polynomial")
    g = f4d.grid(250, 3.0, altitude_m=0.0)
    pl = f4d.plan([g, f4d.sphere(250, 14.0, altitude_m=24.0), g], 2.0)
    traj = pl.trajectory
    assert len(v._shared_runs(traj)) >= 1
    monkeypatch.setattr(v, "ALL_PAIRS_MAX", 0)
    fast = v.min_separation_trajectory(traj, 2.0)
    poly = v.min_separation_trajectory(traj, 2.0, margins_m=np.zeros((traj.n_uavs, traj.n_pieces)))
    assert abs(fast.min_distance_m - poly.min_distance_m) < 1e-9 and fast.pair == poly.pair
    assert abs(fast.t_s - poly.t_s) < 1e-6 and fast.violations == poly.violations == 0


def test_zero_length_pieces_give_no_segment(tmp_path):
    """A mission-profile show with a 0 s hold between two stages has zero-length shared pieces; segments.csv
    must leave them out (``read_segments`` refuses t1_s <= t0_s), and the file reads back to the same motion."""
    start = f4d.grid(16, 4.0, altitude_m=0.0)
    ring = f4d.circle(10, 12.0, altitude_m=15.0)
    wall = f4d.grid(16, 4.0, altitude_m=20.0, center_m=(0.0, 30.0))
    pl = f4d.plan([start, ring, wall, start], 2.0, hold_s=[2.0, 3.0, 0.0, 1.5], profile="mission")
    assert (pl.trajectory.durations_s == 0).any()  # the case
    path = tmp_path / "segments.csv"
    path.write_text(segments_csv(pl.trajectory))
    rows = np.array([[float(v) for v in r.split(",")[:3]] for r in path.read_text().splitlines()[1:]])
    assert (rows[:, 2] > rows[:, 1]).all()
    back = read_segments(path)
    t = np.linspace(0.0, pl.trajectory.times_s[-1], 2001)
    assert np.abs(back.positions_at(t) - pl.trajectory.positions_at(t)).max() < 1e-9
