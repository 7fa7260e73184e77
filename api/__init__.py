"""The lyapcert verification service: ``lyapcert/v1`` certificates in over HTTP, verification reports out.

Layout (FastAPI's larger-application shape; HTTP ends in ``api/``, nothing here solves anything):

* ``settings``  typed settings from flags and ``LYAPCERT_API_*`` environment variables
* ``app``       the app factory; its lifespan builds the worker pool and the job store
* ``routers/``  one router per resource: health, schema, verify, jobs, and the offline docs pages
* ``schemas``   request/response bodies and the parsing of a request into a ``TaskSpec``
* ``tasks``     ``TaskSpec`` (one compact copy of a validated request) and ``TaskError``
* ``errors``    the one JSON error shape and its handlers
* ``limits``    the body-size middleware and the HTTP protocol with a request-head timeout
* ``deps``      dependencies as typed aliases, among them the optional bearer token
* ``pool``      the bounded pool of worker processes (cancellation kills and replaces a worker)
* ``pool_task`` ``Task`` (a task as the pool holds it) and ``TaskOutcome`` (how it ended)
* ``worker_process``  the server's handle on one worker process (pipes, ready, alive, kill)
* ``worker``    what runs inside a worker process (calls ``verifier.verify.verify_certificate``)
* ``store``     the SQLite job store (schema, transitions, retention, migration of older stores)
* ``job_record``  ``JobRecord``: one row of the store decoded, and how a damaged row reads
* ``store_file``  the store's path checks and its one-server lock (``StoreError``)
* ``jobs``      ties store and pool together (submit, cancel, recover)
* ``testing``   ``serve()``: a real server in a subprocess for tests

Importing this package does no work; ``python -m api`` starts the server.
"""
