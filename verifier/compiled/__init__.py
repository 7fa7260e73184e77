"""A certificate compiled once into float64 arrays: ``Problem`` (the networks, the closed loop, the
region, the claim) and ``SeparableProblem`` (W, h, pi, the boxes, weights, parts and units, at
O(N)); the disturbance, the units every problem is solved in, the rounding error of a float64
violation, the equilibrium check, a controller's distance from an affine law.

Modules: ``affinity``, ``disturbance``, ``equilibrium``, ``linear``, ``problem``, ``roundoff``, ``scaling``,
``separable_eval``, ``separable_parts``, ``separable_problem``, ``separable_units``.
"""
