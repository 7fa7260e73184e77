"""The two forms of V as ``Form``s of the one loop (``trainer.run.loop``): the network form
(Algorithm 1's episode) and the separable form (its networks, state and certificates), with the
types the loop and the forms share; and the per-vehicle polygons of a robust product set
(``trainer.robust_product``).

Modules: ``form_types``, ``network_form``, ``separable_form``, ``separable_nets``, ``separable_state``,
``separable_writes``, ``vehicle_polytopes``, ``vehicle_chain``.
"""
