"""One router per resource: ``health``, ``schema``, ``verify``, ``jobs``."""
