"""The encoding layer: operators with their three faces (forward, interval, encode), pre-activation
bounds, the solver-neutral MILP, networks and the Lyapunov conditions (paper eq. 7a, 7b) as
constraints, exact graphs and hulls of small controllers, and sound splits of a box.

Modules: ``bounds``, ``conditions``, ``cutoff_bounds``, ``milp``, ``network``, ``operators``, ``region_hull``,
``splitting``, ``univariate``.
"""
