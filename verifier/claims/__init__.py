"""The one claim stage every strategy's results pass (``stage.settle``) and what it derives: what a
verified bound proves, the region of attraction, the start set s*, the sublevel and robust
claims, the guarantee in metres, the string-stability ceiling.

Modules: ``disturbance_gain``, ``guarantee``, ``level_point``, ``proven``, ``rechecked_solve``, ``roa``, ``robust``,
``stage``, ``start_set``, ``string_ceiling``, ``sublevel``.
"""
