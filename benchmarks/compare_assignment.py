"""Wall time of the paper's 100,000-trial 10-UAV comparison (prints figures; asserts nothing).

python benchmarks/compare_assignment.py
"""

import time

from formation4d.assignment.comparison import compare_fixed, compare_random_instances
from formation4d.scenario import demo_scenario

sc = demo_scenario()
for label, run in [
    ("demo one-line -> circle", lambda: compare_fixed(sc.formations[0], sc.formations[1], (100000,), ("distance",))),
    ("random instances, 10 UAVs", lambda: compare_random_instances(10, (100000,), ("distance",))),
]:
    t0 = time.perf_counter()
    comp = run()
    wall = time.perf_counter() - t0
    print(f"{label}: 100,000 trials, whole run {wall:.2f} s")
    for r in comp.rows:
        print(
            f"  {r.method:<10} mean {r.mean_total_m:10.4f} m  time_s {r.time_s:8.4f}  "
            f"({r.time_per_trial_s * 1e6:7.2f} us/trial)  optimum {r.optimal_fraction:6.1%}"
        )
