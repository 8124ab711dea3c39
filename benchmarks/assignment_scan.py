"""The distance cost's exact scans (formation4d.assignment.scan) at scale: per stage of a family variant, the
sparse assignment's CPU time and how much of it the scans took, compiled (numba) or on the numpy path.

    python benchmarks/assignment_scan.py                      # variant 16000:61:1 (torus > text), compiled
    python benchmarks/assignment_scan.py --one 16000:13:3     # another variant (benchmarks/family.py ids)
    python benchmarks/assignment_scan.py --numpy              # every scan on the numpy path (the old code)

The stage problems are the variant's formations in order (forms[i] -> forms[i + 1]), cost forced to the
distance cost. CPU time is user + system of this process (threads add up), so a loaded machine inflates it less
than wall time; the first compiled call of the process (numba's import and cached code) is timed separately.
Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import family  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--one", default="16000:61:1", metavar="N:SEED:INDEX", help="family variant (default 16000:61:1)")
    ap.add_argument("--numpy", action="store_true", help="every scan on the numpy path")
    args = ap.parse_args()

    from formation4d.assignment import scan, sparse

    if args.numpy:
        scan.COMPILED_MIN_PAIRS = 1 << 62
    elif scan.have_numba():
        t = time.process_time()
        scan.row_best_compiled(np.zeros((2, 3)), np.eye(3), np.zeros(3), 1)
        print(f"first compiled call (numba import, cached code): {time.process_time() - t:.2f} s CPU")
    spent = []
    inner = sparse.row_best

    def timed(A, B, p, k):
        t = time.process_time()
        out = inner(A, B, p, k)
        spent.append((len(A) * len(B), time.process_time() - t))
        return out

    sparse.row_best = timed
    v = family.variant(*family._parse_id(args.one))
    forms, _ = family.formations(v)
    print(f"variant {args.one} ({family._shapes(v)}), distance cost, scans {'numpy' if args.numpy else 'compiled'}")
    for i in range(len(forms) - 1):
        spent.clear()
        t = time.process_time()
        r = sparse.assign_fast(forms[i], forms[i + 1], "distance")
        cpu = time.process_time() - t
        pairs = sum(s[0] for s in spent)
        scans = sum(s[1] for s in spent)
        print(
            f"stage {i + 1}: {len(forms[i])} -> {len(forms[i + 1])}: {cpu:.2f} s CPU, scans {scans:.2f} s "
            f"({len(spent)} calls, {pairs / 1e6:.0f} M pairs), cost {r.total_cost:.6f} m, "
            f"{'certified optimal' if r.optimal else f'gap {r.gap:.2e}'}"
        )


if __name__ == "__main__":
    main()
