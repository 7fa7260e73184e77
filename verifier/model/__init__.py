"""The certificate document (``lyapcert/v1``): the pydantic models, their limits, reading and writing
them, certificates built from arrays, torch or ONNX networks and ``SYSTEM.json``, and the
certificates with closed-form answers.

Modules: ``certificate``, ``certificate_build``, ``certificate_io``, ``certificate_limits``,
``certificate_systems``, ``known_cases``, ``onnx_import``, ``polyhedral``, ``system_file``, ``torch_import``.
"""
