"""lyapcert's verifier: proves or refutes the Lyapunov conditions of a ``lyapcert/v1`` certificate.

Entry points: ``verifier.verify.verify_certificate`` (library), ``python -m verifier`` (CLI).
"""
