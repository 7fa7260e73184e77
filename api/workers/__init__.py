"""The bounded pool of worker processes: a task as the pool holds it, what runs inside a worker,
the server's handle on one worker process, ``TaskSpec`` (one validated request).

Modules: ``pool``, ``pool_task``, ``tasks``, ``worker``, ``worker_process``.
"""
