"""Assignment at scale: ground grid (3 m) -> sphere, squared cost (prints figures; asserts nothing).

    python benchmarks/assignment_scale.py [N ...]      (default 1000 3000 5000 16000)

For each N: formation4d.assignment.sparse.assign_fast wall time, peak traced Python/numpy memory (tracemalloc) and
the process's peak RSS so far, whether the result is certified optimal (else its proven gap), and scipy's
dense linear_sum_assignment (matrix build included) for comparison where affordable (N <= 3000).
"""

import math
import resource
import sys
import time
import tracemalloc

from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import formation4d as f4d
from formation4d.assignment.sparse import assign_fast

sizes = [int(x) for x in sys.argv[1:]] or [1000, 3000, 5000, 16000]
print(
    f"{'N':>6} {'fast s':>8} {'traced MiB':>10} {'maxRSS MiB':>10} {'rounds':>6} {'result':<22} "
    f"{'scipy s':>8} {'same cost':>9}"
)
for n in sizes:
    g = f4d.grid(n, 3.0, altitude_m=0)
    r_m = math.sqrt(n * 9 / (4 * math.pi))
    s = f4d.sphere(n, r_m, altitude_m=r_m + 10)
    tracemalloc.start()
    t0 = time.perf_counter()
    res = assign_fast(g, s, "squared")
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    verdict = "certified optimal" if res.optimal else f"gap {res.gap:.2e}"
    line = f"{n:>6} {wall:>8.3f} {peak:>10.1f} {rss:>10.0f} {res.iterations:>6} {verdict:<22}"
    if n <= 3000:
        t0 = time.perf_counter()
        c = cdist(g, s, "sqeuclidean")
        r, cc = linear_sum_assignment(c)
        ws = time.perf_counter() - t0
        same = abs(c[r, cc].sum() - res.total_cost) <= 1e-9 * res.total_cost
        line += f" {ws:>8.3f} {str(bool(same)):>9}"
    print(line, flush=True)
