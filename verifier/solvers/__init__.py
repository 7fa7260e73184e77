"""Solvers and how a sub-problem is run: HiGHS (``HighsSolver``), the CVXPY cross-check, one box's
sub-problem re-checked in float64 (``solve_box``), Ray tasks, one request's deadline.

Modules: ``crosscheck_cvxpy``, ``deadline``, ``highs_backend``, ``ray_executor``, ``subproblem``.
"""
