"""The physical side of lyapcert: a heterogeneous vehicle platoon, its scenarios and controllers.

``platoon`` simulates a predecessor-following platoon with a constant distance headway (paper eq. 1-5),
runs the paper's baselines (linear feedback, DMPC) and a certified neural controller, and measures them
the way the paper does (per-vehicle RMSE with 95% confidence intervals, collisions, minimum gap).
Run ``python -m platoon --help``.  Importing the package does no work and pulls in no heavy modules.
"""
