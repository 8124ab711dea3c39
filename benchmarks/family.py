"""Performance fuzz: seeded show variants at scale, the worst case reported, not the best.

    python benchmarks/family.py                                  # N = 4000, 8000, 16000; 20 variants each
    python benchmarks/family.py --sizes 16000 --count 20 --seed 7
    python benchmarks/family.py --one 16000:7:3                  # variant 3 of seed 7 at N = 16000, in this process
    python benchmarks/family.py --describe 16000:7:3             # its parameters only

Every variant is a three-formation show: a ground grid of any shape (rows x columns not square, spacing
1.5-4 m) -> a shape in the air (sphere, torus, cube surface, a planar text/logo-like pattern standing upright,
a random cloud, i.e. a jittered 3D lattice; 0.8-1.3x its natural size, its lowest slot 5-60 m above the ground)
-> a landing grid (another size, shifted and rotated). One variant in three (``then``, drawn from a stream of its
own) flies on from the first shape to a second one before landing -- an air-to-air stage, such as the torus ->
3D lattice show that ran out of methods at 16,000. Some variants have spares (the air shape has fewer slots
than UAVs) or empty slots (more), and either cost. The safe distance is 2 m or, when a formation is closer than
that, its closest pair (so every formation is spaced at least d_safe apart: the planner must never answer "no
safe plan").

Each variant runs in a fresh process (its peak resident memory is its own); the parent measures the whole
process wall time, imports included, and its CPU time (user + system: on a loaded machine the closer figure to
the quiet wall time, though threads count twice). Per N it prints the median and the WORST whole-process time and
peak memory, the number that exited non-zero, the worst instance's parameters and where its time went per step
(each stage's assignment and avoidance; the makespan bound, the time law, the trajectory rows and the
verification, timed by wrapping the functions plan() calls, as ``benchmarks/scale.py --record`` does).
Figures are printed, never asserted. Report figures from a seed you did not develop on.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SHAPES = ("sphere", "torus", "cube", "text", "cloud")


def _grid(n, spacing, columns, angle_deg=0.0, shift=(0.0, 0.0)):
    import formation4d as f4d

    return f4d.grid(n, spacing, center_m=shift, altitude_m=0.0, heading_deg=angle_deg, columns=columns)


def _torus(n, spacing, factor):
    """n points on a torus (major radius 2.5x minor), spread by a 2D golden-ratio lattice over its angles."""
    r = factor * math.sqrt(n * spacing * spacing / (4 * math.pi * math.pi * 2.5))  # area 4 pi^2 R r
    big = 2.5 * r
    k = np.arange(n) + 0.5
    u = 2 * math.pi * k / n
    v = 2 * math.pi * ((k * (math.sqrt(5) - 1) / 2) % 1.0)
    # area element ~ (R + r cos v): thin out the inner side by warping v (inverse of v + (r / R) sin v)
    for _ in range(8):
        v = v - (v + (r / big) * np.sin(v) - 2 * math.pi * ((k * (math.sqrt(5) - 1) / 2) % 1.0)) / (
            1 + (r / big) * np.cos(v)
        )
    return np.column_stack([(big + r * np.cos(v)) * np.cos(u), (big + r * np.cos(v)) * np.sin(u), r * np.sin(v)])


def _cube(n, spacing, factor):
    """n points on the surface of a cube: a square grid on each face, the last face's surplus dropped."""
    per = math.ceil(n / 6)
    m = math.ceil(math.sqrt(per))
    side = factor * m * spacing
    t = (np.arange(m) + 0.5) / m * side - side / 2
    a, b = [x.ravel() for x in np.meshgrid(t, t)]
    h = np.full_like(a, side / 2)
    faces = [np.column_stack(c) for c in ((a, b, h), (a, b, -h), (a, h, b), (a, -h, b), (h, a, b), (-h, a, b))]
    return np.vstack(faces)[:n]


def _text(n, spacing, factor, rng):
    """A planar text/logo-like pattern standing upright (x-z plane): random bold strokes on a grid, as many
    grid points as needed kept."""
    s = spacing * factor
    cells = int(n * 2.2)
    w = int(math.ceil(math.sqrt(cells * 4)))
    h = int(math.ceil(cells / w))
    mask = np.zeros((h, w), bool)
    while mask.sum() < n:
        if rng.random() < 0.5:  # horizontal stroke
            y, x = rng.integers(0, h), rng.integers(0, w)
            mask[max(0, y - 2) : y + 2, x : x + rng.integers(w // 20 + 2, w // 4 + 3)] = True
        else:
            y, x = rng.integers(0, h), rng.integers(0, w)
            mask[y : y + rng.integers(h // 6 + 2, h // 2 + 3), max(0, x - 2) : x + 2] = True
    yy, xx = np.nonzero(mask)
    pts = np.column_stack([xx * s, np.zeros(len(xx)), yy * s])[:n]
    return pts - pts.mean(axis=0)


def _cloud(n, spacing, factor, rng):
    """A random cloud: a jittered cubic lattice (jitter 20 % of the spacing, so points stay >= 0.6x apart)."""
    s = spacing * factor
    m = math.ceil(n ** (1 / 3))
    g = np.array(np.meshgrid(*[np.arange(m)] * 3, indexing="ij")).reshape(3, -1).T[:n].astype(float)
    g += rng.uniform(-0.2, 0.2, g.shape)
    pts = g * s
    return pts - pts.mean(axis=0)


def variant(n: int, seed: int, index: int) -> dict:
    """The parameters of variant ``index`` of ``seed`` at N = n (a pure function of the three)."""
    rng = np.random.default_rng([seed, n, index])
    shape = SHAPES[index % len(SHAPES)] if index < len(SHAPES) else str(rng.choice(SHAPES))
    aspect = rng.uniform(0.4, 1.0)
    cols = max(2, int(round(math.sqrt(n / aspect))))
    extra = int(rng.choice([0, 0, 0, -1, 1]) * rng.integers(1, max(2, n // 50)))  # spares (-) or empty slots (+)
    second = np.random.default_rng([seed, n, index, 2])  # its own stream: the parameters above stay as they were
    then = None
    if second.random() < 1 / 3:
        then = {
            "shape": str(second.choice(SHAPES)),
            "air_spacing_m": round(float(second.uniform(2.0, 4.0)), 3),
            "size_factor": round(float(second.uniform(0.8, 1.3)), 3),
            "altitude_m": round(float(second.uniform(5.0, 60.0)), 2),
        }
    return {
        "n": n,
        "seed": seed,
        "index": index,
        "shape": shape,
        "grid_spacing_m": round(float(rng.uniform(1.5, 4.0)), 3),
        "grid_columns": cols,
        "air_spacing_m": round(float(rng.uniform(2.0, 4.0)), 3),
        "size_factor": round(float(rng.uniform(0.8, 1.3)), 3),
        "altitude_m": round(float(rng.uniform(5.0, 60.0)), 2),
        "air_slots": n + extra,
        "land_columns": max(2, int(round(math.sqrt(n / rng.uniform(0.4, 1.0))))),
        "land_shift_m": [round(float(x), 2) for x in rng.uniform(-3.0, 3.0, 2)],
        "land_angle_deg": round(float(rng.choice([0.0, rng.uniform(0, 90)])), 2),
        "cost": str(rng.choice(["squared", "squared", "distance"])),
        "shape_seed": int(rng.integers(0, 2**31)),
        "then": then,
    }


def _air(shape, m, s, fac, altitude_m, rng):
    """``m`` slots of ``shape`` (spacing ``s``, size factor ``fac``), its lowest slot ``altitude_m`` up."""
    import formation4d as f4d

    if shape == "sphere":
        air = f4d.sphere(m, fac * math.sqrt(m * s * s / (4 * math.pi)))
    elif shape == "torus":
        air = _torus(m, s, fac)
    elif shape == "cube":
        air = _cube(m, s, fac)
    elif shape == "text":
        air = _text(m, s, fac, rng)
    else:
        air = _cloud(m, s, fac, rng)
    return air - np.array([0.0, 0.0, air[:, 2].min()]) + np.array([0.0, 0.0, altitude_m])


def formations(v: dict):
    """The formations of a variant (three, or four with ``then``) and its safe distance."""
    from formation4d.formations import closest_pair

    n, m = v["n"], v["air_slots"]
    rng = np.random.default_rng(v["shape_seed"])
    air = _air(v["shape"], m, v["air_spacing_m"], v["size_factor"], v["altitude_m"], rng)
    ground = _grid(n, v["grid_spacing_m"], v["grid_columns"])
    land = _grid(n, v["grid_spacing_m"], v["land_columns"], v["land_angle_deg"], tuple(v["land_shift_m"]))
    forms = [ground, air, land]
    then = v.get("then")
    if then:  # a second shape in the air: an air-to-air stage (every UAV moves between two 3D formations)
        forms.insert(2, _air(then["shape"], m, then["air_spacing_m"], then["size_factor"], then["altitude_m"], rng))
    d_safe = min(2.0, min(closest_pair(f)[2] for f in forms))
    return forms, math.floor(d_safe * 1000) / 1000


sys.path.insert(0, str(Path(__file__).resolve().parent))
from scale import RECORD_STEPS as STEPS  # noqa: E402  (the same steps, timed the same way)
from scale import time_steps, with_rest  # noqa: E402


def run_one(v: dict, show_progress: bool = False) -> dict:
    """Plan + verify one variant in this process (default method and time law); where the time went."""

    import formation4d as f4d
    from formation4d.errors import UnsafePlanError

    forms, d_safe = formations(v)
    spent = time_steps(STEPS)
    t0 = time.perf_counter()
    out = {"d_safe_m": d_safe}
    try:
        pl = f4d.plan(
            forms,
            d_safe,
            cost=v["cost"],
            progress=(lambda msg: print(msg, file=sys.stderr, flush=True)) if show_progress else None,
        )
    except UnsafePlanError as exc:
        out.update(ok=False, error=str(exc)[:300])
        pl = None
    out["plan_s"] = time.perf_counter() - t0
    if pl is not None:
        steps = {}
        for s in pl.stages:
            cert = s.assignment.certificate
            steps[f"stage {s.index} assignment ({cert.method if cert else 'dense'})"] = s.assignment_time_s
            steps[f"stage {s.index} avoidance ({s.motion.strategy}, {s.motion.layers_used} layers)"] = (
                s.avoidance_time_s
            )
        steps.update(spent)
        with_rest(steps, out["plan_s"])
        out.update(
            ok=bool(pl.report.ok),
            min_sep_m=pl.report.separation.min_distance_m,
            optimal=[bool(s.assignment.optimal) for s in pl.stages],
            steps=steps,
        )
    out["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def _shapes(v: dict) -> str:
    return v["shape"] + (">" + v["then"]["shape"] if v.get("then") else "")


def _parse_id(text):
    n, seed, index = (int(x) for x in text.split(":"))
    return n, seed, index


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4000,8000,16000", help="comma-separated N (default 4000,8000,16000)")
    ap.add_argument("--count", type=int, default=20, help="variants per N (default 20)")
    ap.add_argument("--seed", type=int, default=0, help="family seed (default 0)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds before a variant is killed")
    ap.add_argument("--one", metavar="N:SEED:INDEX", help="run one variant in this process and print its JSON")
    ap.add_argument("--describe", metavar="N:SEED:INDEX", help="print one variant's parameters")
    ap.add_argument("--progress", action="store_true", help="with --one: the planner's stage lines on stderr")
    args = ap.parse_args()
    if args.describe:
        print(json.dumps(variant(*_parse_id(args.describe))))
        return
    if args.one:
        v = variant(*_parse_id(args.one))
        print(json.dumps({"variant": v, **run_one(v, args.progress)}))
        return
    print(
        f"performance fuzz, seed {args.seed}, {args.count} variants per N, default method and time law, each in a "
        f"fresh process; load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at start"
    )
    for n in (int(x) for x in args.sizes.split(",") if x):
        rows = []
        for index in range(args.count):
            ident = f"{n}:{args.seed}:{index}"
            t = time.perf_counter()
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            try:
                r = subprocess.run(
                    [sys.executable, __file__, "--one", ident], capture_output=True, text=True, timeout=args.timeout
                )
                wall = time.perf_counter() - t
                if r.returncode or not r.stdout.strip():
                    tail = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""
                    d = {"variant": variant(n, args.seed, index), "ok": False, "error": f"exit {r.returncode}: {tail}"}
                else:
                    d = json.loads(r.stdout.strip().splitlines()[-1])
            except subprocess.TimeoutExpired:
                wall = time.perf_counter() - t
                d = {"variant": variant(n, args.seed, index), "ok": False, "error": f"killed after {args.timeout} s"}
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            d["wall_s"] = wall
            d["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            rows.append(d)
            v = d["variant"]
            top = sorted(d.get("steps", {}).items(), key=lambda kv: -kv[1])[:3]
            status = "ok" if d.get("ok") else "FAILED " + d.get("error", "")
            print(
                f"  N={n} #{index:<2} {_shapes(v):<12} {wall:7.2f} s (cpu {d['cpu_s']:7.2f} s)  "
                f"peak {d.get('peak_mib', math.nan):6.0f} MiB  "
                f"{status}  " + ", ".join(f"{k} {t:.1f} s" for k, t in top),
                flush=True,
            )
        walls = [d["wall_s"] for d in rows]
        cpus = [d["cpu_s"] for d in rows]
        peaks = [d["peak_mib"] for d in rows if "peak_mib" in d] or [math.nan]  # a killed variant has none
        worst = max(rows, key=lambda d: d["wall_s"])
        print(
            f"N={n}: whole process median {statistics.median(walls):.2f} s, worst {max(walls):.2f} s (CPU time: median "
            f"{statistics.median(cpus):.2f} s, worst {max(cpus):.2f} s); peak memory "
            f"median {statistics.median(peaks):.0f} MiB, worst {max(peaks):.0f} MiB; "
            f"{sum(not d.get('ok') for d in rows)} of {len(rows)} without a verified plan"
        )
        print(f"  worst instance ({n}:{args.seed}:{worst['variant']['index']}): {json.dumps(worst['variant'])}")
        for name, sec in worst.get("steps", {}).items():
            print(f"    {name:<52} {sec:7.2f} s")
        print(
            f"    {'imports and process start (wall - plan)':<52} {worst['wall_s'] - worst.get('plan_s', 0):7.2f} s",
            flush=True,
        )
    print(f"load {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
