"""The lyapcert verification service: ``lyapcert/v1`` certificates in over HTTP, verification reports out.

Layout (FastAPI's larger-application shape; HTTP ends in ``api/``, nothing here solves anything):

* ``settings``  typed settings from flags and ``LYAPCERT_API_*`` environment variables
* ``app``       the app factory; its lifespan builds the worker pool and the job store
* ``routers/``  one router per resource: health, schema, verify, jobs, and the offline docs pages
* ``web/``      the HTTP edge: bodies (``schemas``), where they are parsed (``parsing``), the one
  error shape (``errors``), the body-size and request-head limits (``limits``), dependencies (``deps``)
* ``jobs/``     jobs that outlive the server: ``manager`` (submit, cancel, recover), the SQLite
  ``store``, its path checks and lock (``store_file``), one row decoded (``job_record``)
* ``workers/``  the bounded ``pool`` of worker processes, ``pool_task``, the server's handle on one
  worker process (``worker_process``), what runs inside it (``worker``), ``TaskSpec`` (``tasks``)
* ``testing``   ``serve()``: a real server in a subprocess for tests

Importing this package does no work; ``python -m api`` starts the server.
"""
