"""The strategies, peers that take a compiled problem and return per condition its bounds, points
and a provisional ``proven``: monolithic (its plans: level set, block box; its driver and the
attack before the MILPs) and, in ``compositional/``, the compositional proof.

Modules: ``attack``, ``block_box``, ``driver``, ``level_set``, ``level_units``, ``monolithic``, ``monolithic_plan``,
``compositional/``.
"""
