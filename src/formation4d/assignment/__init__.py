"""Task assignment (paper §3.1): which UAV flies to which slot, and the paper's §4.1 comparison of solvers.

* :mod:`.costs` -- ``COSTS``, :func:`cost_matrix`, the :class:`Assignment` result, :func:`assignment_from_permutation`
* :mod:`.dense` -- :func:`assign` / :func:`load_solver`: the exact solver (scipy), handing big fleets to ``.sparse``
* :mod:`.sparse` -- :func:`~.sparse.assign_fast`: certified sparse column generation for thousands of UAVs
  (OR-tools, lapx)
* :mod:`.auction` -- Bertsekas' forward auction with epsilon-scaling (the paper's alternative)
* :mod:`.random` -- seeded uniform random assignment (the paper's baseline)
* :mod:`.comparison` -- Hungarian vs auction vs random over many trials (the core of ``compare-assignment``)

Nothing here imports the files, the CLI, the exports or the plotting. The names below are the solver API;
the alternatives and the comparison are imported from their modules.
"""

from __future__ import annotations

from .costs import COSTS, Assignment, assignment_from_permutation, cost_matrix
from .dense import DENSE_MAX_N, assign, load_solver

__all__ = ["COSTS", "DENSE_MAX_N", "Assignment", "assign", "load_solver", "cost_matrix", "assignment_from_permutation"]
