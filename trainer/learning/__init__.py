"""One episode's learning: the learner (batches, losses, the inner loop), the losses L_V, L_pi and
the long-platoon guide, the robust claim's loss term and level, the set D, points of a box and
sampled checks, the box curriculum.

Modules: ``curriculum``, ``dataset``, ``guide``, ``guide_config``, ``learner``, ``losses``, ``robust_claim``,
``sampling``.
"""
