"""A run in ``DIR``: the training loop, the verifier as its oracle, what an episode's check found,
``state.pt``, ``checkpoint.json``, ``history.csv``, the progress display.

Modules: ``checkpoint``, ``history``, ``loop``, ``oracle``, ``outcome``, ``progress``, ``state``.
"""
