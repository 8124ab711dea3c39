"""Random scenarios through the CLI's own code path, every written plan checked by an independent oracle.

    python benchmarks/fuzz.py --count 10000 --seed 0 [--out DIR] [--max-n 200]

Each scenario (planar, 3D box, crossing, swap, line<->circle, column, coincident start and slot; N from 2 to
200, 1-3 stages, both costs, every method and strategy) is written as formation CSVs and run through
``formation4d.cli.main(["plan", ...])`` in-process. Every plan written (exit 0) is read back from
``trajectories.csv`` with the csv module alone and checked by dense sampling: straight lines between rows,
every pair at least d_safe - 2 cm apart at every row instant of any UAV and 8 instants between (rows stay
within 1 cm of the smooth motion, so two UAVs may come 2 cm closer on the rows than in the verified motion),
UAV k starting at row k of the start formation, every formation formed at its stage instant. A failure is: exit
3 (a bug), exit 0 with the oracle disagreeing, or the default method taking longer than 20 s with N <= 200.
Prints the counts of exit 0/1/2/3 and every failure's inputs.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

KINDS = ("planar", "box3d", "crossing", "swap", "line-circle", "column", "coincident")
METHODS = (
    ("layers", "altitude"),
    ("layers", "stagger"),
    ("layers", "offsets"),
    ("layers", "auto"),
    ("paper", None),
    ("straight", None),
)
BOUND_S = 20.0


def _spread(rng, n, d, dims, side):
    """n points at least d apart, uniform in a box (a jittered grid when rejection gets slow)."""
    pts = np.empty((0, 3))
    tries = 0
    while len(pts) < n and tries < 50 * n:
        p = np.zeros(3)
        p[:dims] = rng.uniform(0, side, dims)
        if not len(pts) or np.min(np.linalg.norm(pts - p, axis=1)) >= d:
            pts = np.vstack([pts, p])
        tries += 1
    if len(pts) < n:
        m = int(math.ceil(n ** (1 / dims)))
        g = np.array(np.meshgrid(*[np.arange(m)] * dims, indexing="ij")).reshape(dims, -1).T[:n] * d * 1.2
        pts = np.zeros((n, 3))
        pts[:, :dims] = g
    return pts


def _line(n, sp, z=10.0):
    return np.column_stack([np.arange(n) * sp, np.zeros(n), np.full(n, z)])


def _circle(n, d, z=10.0):
    r = max(d * n / (2 * math.pi) * 1.05, d)
    a = 2 * math.pi * np.arange(n) / n
    return np.column_stack([r * np.sin(a), r * np.cos(a), np.full(n, z)])


def scenario(rng, max_n=200):
    """(kind, formations, d_safe, cost, method, strategy)."""
    kind = KINDS[rng.integers(len(KINDS))]
    n = int(np.clip(round(math.exp(rng.uniform(math.log(2), math.log(max_n)))), 2, max_n))
    d = float(rng.choice([0.5, 1.0, 2.0, 3.0]))
    stages = int(rng.integers(1, 4))
    forms = []
    for k in range(stages + 1):
        sp = d * float(rng.choice([1.0, 1.2, 1.5, 2.0]))
        shift = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30), 0.0])
        if kind == "planar":
            f = _spread(rng, n, d, 2, sp * math.sqrt(n) * 1.5) + [0, 0, 10]
        elif kind == "box3d":
            f = _spread(rng, n, d, 3, sp * n ** (1 / 3) * 1.5) + [0, 0, 2]
        elif kind == "crossing":
            f = _line(n, sp)
            if k % 2:
                f = f[:, [1, 0, 2]] + [f[:, 0].mean(), -f[:, 0].mean(), 0]
        elif kind == "swap":
            f = forms[0][rng.permutation(n)] if k else _spread(rng, n, d, 2, sp * math.sqrt(n) * 1.5) + [0, 0, 10]
            shift[:] = 0
        elif kind == "line-circle":
            f = _line(n, sp) if k % 2 == 0 else _circle(n, sp)
        elif kind == "column":
            f = (
                _line(n, sp, z=float(rng.choice([0.0, 10.0])))
                if k % 2 == 0
                else np.column_stack(
                    [np.full(n, rng.uniform(0, n * sp)), np.zeros(n), float(rng.choice([0.0, 5.0])) + np.arange(n) * d]
                )
            )
            shift[:2] = 0
        else:  # coincident: about half of the next slots are where UAVs start
            if k == 0:
                f = _spread(rng, n, d, 2, sp * math.sqrt(n) * 1.5) + [0, 0, 10]
            else:
                f = forms[-1].copy()
                moved = rng.permutation(n)[: n // 2]
                f[moved] += [sp * math.sqrt(n) * 2, 0, 0]
                shift[:] = 0
        forms.append(f + shift)
    cost = ("squared", "distance")[rng.integers(2)]
    method, strategy = METHODS[rng.integers(len(METHODS))] if rng.uniform() < 0.6 else METHODS[0]
    return kind, forms, d, cost, method, strategy


def oracle(path: Path, forms, d, tol=0.02 + 1e-6):
    """None if trajectories.csv is a safe plan through ``forms``, else what is wrong."""
    rows = list(csv.reader(io.StringIO(path.read_text())))
    if [c.strip() for c in rows[0]] != ["uav", "t_s", "x_m", "y_m", "z_m"]:
        return "bad header"
    data = np.array([[float(c) for c in r] for r in rows[1:] if r], dtype=float)
    n = len(forms[0])
    per = [data[data[:, 0] == k + 1][:, 1:] for k in range(n)]
    if any(len(p) == 0 for p in per):
        return "a UAV has no rows"
    if any(np.any(np.diff(p[:, 0]) <= 0) for p in per):
        return "times do not ascend"
    times = np.unique(np.concatenate([p[:, 0] for p in per]))
    dense = np.unique(np.concatenate([times] + [times[:-1] + f * np.diff(times) for f in np.linspace(0, 1, 10)[1:-1]]))

    def track(ts):
        """Every UAV at every instant of ``ts``, (M, N, 3), interpolated a block of instants at a time."""
        for a in range(0, len(ts), 2048):
            block = ts[a : a + 2048]
            yield from np.stack(
                [np.column_stack([np.interp(block, p[:, 0], p[:, c]) for c in (1, 2, 3)]) for p in per], axis=1
            )

    if np.max(np.abs(next(track(times[:1])) - forms[0])) > 1e-3:
        return "UAV k does not start at row k of the start formation"
    for t, pos in zip(dense, track(dense)):
        close = cKDTree(pos).query_pairs(d - tol)
        if close:
            i, j = min(close)
            return f"UAV {i + 1} and UAV {j + 1} {np.linalg.norm(pos[i] - pos[j]):.4f} m apart at t = {t:.3f} s"
    # every formation formed at some row instant (the stage instants)
    for k, f in enumerate(forms[1:], 1):
        tree = cKDTree(f)
        if not any(np.all(q[0] <= 1e-3) and len(set(q[1])) == n for q in map(tree.query, track(times))):
            return f"formation {k} never formed"
    return None


def run_one(rng, work: Path, max_n=200, bound_s: float | None = BOUND_S):
    from formation4d.cli import main

    kind, forms, d, cost, method, strategy = scenario(rng, max_n)
    files = []
    for k, f in enumerate(forms):
        p = work / f"f{k}.csv"
        np.savetxt(p, f, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
        files.append(str(p))
    forms = [np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2) for p in files]  # exactly what the CLI reads
    out = work / "out"
    argv = ["plan", *files, "--safe-distance", f"{d:g}", "--cost", cost, "--method", method, "--out", str(out)]
    if strategy and strategy != "altitude":
        argv += ["--strategy", strategy]
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        rc = main(argv)
    elapsed = time.perf_counter() - t0
    problem = None
    if rc == 3:
        problem = "exit 3: " + err.getvalue().strip()[:300]
    elif rc == 0:
        problem = oracle(out / "trajectories.csv", forms, d)
    if (
        problem is None
        and method == "layers"
        and (strategy or "altitude") == "altitude"
        and len(forms[0]) <= 200
        and bound_s is not None
        and elapsed > bound_s
    ):
        problem = f"took {elapsed:.1f} s (bound {bound_s:g} s)"
    if rc == 2 and "error" in err.getvalue():
        detail = err.getvalue().strip().splitlines()[-1][:200]
    else:
        detail = ""
    shutil.rmtree(out, ignore_errors=True)
    return (
        rc,
        problem,
        dict(
            kind=kind,
            n=len(forms[0]),
            stages=len(forms) - 1,
            d=d,
            cost=cost,
            method=method,
            strategy=strategy,
            seconds=round(elapsed, 2),
            detail=detail,
        ),
        forms,
    )


def fuzz(count: int, seed: int, max_n: int = 200, keep: Path | None = None, log=print, bound_s=BOUND_S):
    """Run ``count`` scenarios; returns (counts by exit status, failures). ``bound_s`` (None: no bound) is the
    wall time a default-method plan may take before it counts as a failure (a figure for this script, not for the
    test suite, whose machine may be loaded)."""
    counts = {0: 0, 1: 0, 2: 0, 3: 0}
    failures = []
    with tempfile.TemporaryDirectory(prefix="formation4d-fuzz-") as tmp:
        for k in range(count):
            rng = np.random.default_rng([seed, k])
            work = Path(tmp) / f"s{k}"
            work.mkdir()
            rc, problem, info, forms = run_one(rng, work, max_n, bound_s)
            counts[rc] = counts.get(rc, 0) + 1
            if problem:
                info.update(scenario=k, seed=seed, exit=rc, problem=problem)
                failures.append(info)
                log(f"FAILURE {info}")
                if keep is not None:
                    dst = keep / f"seed{seed}-s{k}"
                    shutil.copytree(work, dst, dirs_exist_ok=True)
            shutil.rmtree(work, ignore_errors=True)
            if (k + 1) % 100 == 0:
                log(
                    f"{k + 1}/{count}: exit 0 {counts[0]}, 1 {counts[1]}, 2 {counts[2]}, 3 {counts[3]}, "
                    f"failures {len(failures)}"
                )
    return counts, failures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-n", type=int, default=200)
    ap.add_argument("--out", type=Path, help="copy every failing scenario's formation CSVs here")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    counts, failures = fuzz(a.count, a.seed, a.max_n, a.out, log=lambda s: print(s, flush=True))
    print(
        f"{a.count} scenarios (seed {a.seed}) in {time.perf_counter() - t0:.0f} s: exit 0 {counts[0]}, "
        f"exit 1 {counts[1]}, exit 2 {counts[2]}, exit 3 {counts[3]}; {len(failures)} failure(s)"
    )
    for f in failures:
        print("  " + ", ".join(f"{k}={v}" for k, v in f.items()))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
