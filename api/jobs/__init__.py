"""Jobs that outlive the server: the job manager (submit, cancel, recover), the SQLite store, its file
checks and one-server lock, one row decoded (``JobRecord``).

Modules: ``job_record``, ``manager``, ``store``, ``store_file``.
"""
