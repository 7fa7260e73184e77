"""The command line (``python -m verifier``): ``verify``, ``check``, ``schema``, ``from-onnx``, the flags
derived from the options, plain-text tables.

Modules: ``check``, ``flags``, ``from_onnx``, ``main``, ``table``.
"""
