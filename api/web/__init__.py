"""What the HTTP edge does around a router: request and response bodies, where bodies are parsed, the
one error shape, the body-size and request-head limits, the dependencies (bearer token).

Modules: ``deps``, ``errors``, ``limits``, ``parsing``, ``schemas``.
"""
