"""The compositional strategy for a separable V, any N: the attack, the floors,
the parts' MILPs, what they prove, the verdicts, the counterexamples and the
region, in order under one deadline.

Modules: ``counterexample``, ``floors``, ``milps``, ``proof``, ``region``, ``robust``, ``separable_attack``,
``strategy``, ``verdict``.
"""
