"""The command line (``python -m trainer``): the flags derived from ``trainer.config``, flags and TOML
to a ``TrainConfig``, and an own system's options (``--system SYSTEM.json``).

Modules: ``flags``, ``main``, ``own_system``.
"""
