"""The tables of ``tools/restructure.py`` (issue 35): per package, its folders with their modules, and each
folder's docstring.  A table entry absent from the tree is skipped; a module of the tree absent from its table
stops the script (nothing changed)."""

from __future__ import annotations


def table(layout: dict[str, str]) -> dict[str, str]:
    """``{old module: new dotted path below the package}`` from a layout (``old=new`` renames); a module at the
    root maps to itself."""
    return {old: ".".join(filter(None, (pkg, new or old)))
            for pkg, names in layout.items() for old, _, new in (name.partition("=") for name in names.split())}


LAYOUT: dict[str, str] = {
    # the root: the entry point and the vocabulary of what goes in and comes out (the public imports)
    "": "verify options results kinds progress report_words",
    "model": "certificate certificate_io certificate_limits certificate_systems certificate_build system_file "
             "torch_import onnx_import known_cases polyhedral",
    "compiled": "problem linear disturbance equilibrium scaling roundoff affinity "
                "separable_problem separable_eval separable_parts separable_units",
    "encoding": "operators milp bounds cutoff_bounds encoding=network conditions univariate region_hull splitting",
    "solvers": "highs_backend crosscheck_cvxpy ray_executor deadline subproblem",
    "strategies": "monolithic monolithic_plan level_set level_units block_box attack driver",
    "strategies.compositional": "compositional_verify=strategy compositional=milps compositional_floors=floors "
                                "compositional_proof=proof compositional_verdict=verdict "
                                "compositional_counterexample=counterexample compositional_region=region "
                                "separable_attack compositional_robust=robust",
    "claims": "claim_stage=stage claims=proven roa start_set sublevel robust rechecked_solve level_point guarantee "
              "string_ceiling disturbance_gain",
    "cli": "cli=main cli_check=check cli_onnx=from_onnx cli_options=flags table",
}
"""Per folder below ``verifier/`` its modules; ``old=new`` renames (a prefix the folder now says).  A module not
in the tree is skipped (``compositional_robust`` and ``disturbance_gain``: issue 30's branch, once merged;
``level_point``: main after ``0fbc1b7``)."""
TABLE: dict[str, str] = table(LAYOUT)
"""``{old module: new dotted path below verifier}``; a module at the root maps to itself."""

PACKAGES: dict[str, str] = {
    "model": "The certificate document (``lyapcert/v1``): the pydantic models, their limits, reading and writing\n"
             "them, certificates built from arrays, torch or ONNX networks and ``SYSTEM.json``, and the\n"
             "certificates with closed-form answers.",
    "compiled": "A certificate compiled once into float64 arrays: ``Problem`` (the networks, the closed loop, the\n"
                "region, the claim) and ``SeparableProblem`` (W, h, pi, the boxes, weights, parts and units, at\n"
                "O(N)); the disturbance, the units every problem is solved in, the rounding error of a float64\n"
                "violation, the equilibrium check, a controller's distance from an affine law.",
    "encoding": "The encoding layer: operators with their three faces (forward, interval, encode), pre-activation\n"
                "bounds, the solver-neutral MILP, networks and the Lyapunov conditions (paper eq. 7a, 7b) as\n"
                "constraints, exact graphs and hulls of small controllers, and sound splits of a box.",
    "solvers": "Solvers and how a sub-problem is run: HiGHS (``HighsSolver``), the CVXPY cross-check, one box's\n"
               "sub-problem re-checked in float64 (``solve_box``), Ray tasks, one request's deadline.",
    "strategies": "The strategies, peers that take a compiled problem and return per condition its bounds, points\n"
                  "and a provisional ``proven``: monolithic (its plans: level set, block box; its driver and the\n"
                  "attack before the MILPs) and, in ``compositional/``, the compositional proof.",
    "strategies.compositional": "The compositional strategy for a separable V, any N: the attack, the floors,\n"
                                "the parts' MILPs, what they prove, the verdicts, the counterexamples and the\n"
                                "region, in order under one deadline.",
    "claims": "The one claim stage every strategy's results pass (``stage.settle``) and what it derives: what a\n"
              "verified bound proves, the region of attraction, the start set s*, the sublevel and robust\n"
              "claims, the guarantee in metres, the string-stability ceiling.",
    "cli": "The command line (``python -m verifier``): ``verify``, ``check``, ``schema``, ``from-onnx``, the flags\n"
           "derived from the options, plain-text tables.",
}

TRAINER_LAYOUT: dict[str, str] = {
    # the root: the typed options every folder reads, and every ``python -m trainer.m`` of the docs and of the
    # checkpoints' metadata (``python -m trainer`` is ``__main__``)
    "": "config start_set start_set_config perf_guide perf_certify perf_separable robust_set separable impulse_storage",
    "cli": "cli=main cli_config=flags cli_system=own_system",
    "model": "models dynamics linear_plant linear_init export",
    "forms": "form_types network_form separable_form separable_nets separable_state separable_writes",
    "learning": "learner losses robust_claim guide guide_config dataset sampling curriculum",
    "run": "loop oracle outcome state checkpoint history progress",
}
"""Per folder below ``trainer/`` its modules (``robust_claim``: branch rob30t, once merged)."""
TRAINER_TABLE: dict[str, str] = table(TRAINER_LAYOUT)

TRAINER_PACKAGES: dict[str, str] = {
    "cli": "The command line (``python -m trainer``): the flags derived from ``trainer.config``, flags and TOML\n"
           "to a ``TrainConfig``, and an own system's options (``--system SYSTEM.json``).",
    "model": "What is trained and what it controls: the torch networks V and pi (``models.build``), the closed\n"
             "loops in torch (the platoon, an own linear plant), the closed-form linear starts, and networks <->\n"
             "``lyapcert/v1`` certificates.",
    "forms": "The two forms of V as ``Form``s of the one loop (``trainer.run.loop``): the network form\n"
             "(Algorithm 1's episode) and the separable form (its networks, state and certificates), with the\n"
             "types the loop and the forms share.",
    "learning": "One episode's learning: the learner (batches, losses, the inner loop), the losses L_V, L_pi and\n"
                "the long-platoon guide, the robust claim's loss term and level, the set D, points of a box and\n"
                "sampled checks, the box curriculum.",
    "run": "A run in ``DIR``: the training loop, the verifier as its oracle, what an episode's check found,\n"
           "``state.pt``, ``checkpoint.json``, ``history.csv``, the progress display.",
}

API_LAYOUT: dict[str, str] = {
    # the root: the app factory (``api.app:create_app``), the settings, the test server (``api.testing``)
    "": "app settings testing",
    "web": "schemas parsing errors limits deps",
    "jobs": "jobs=manager store store_file job_record",
    "workers": "pool pool_task worker worker_process tasks",
}
"""Per folder below ``api/`` its modules; ``api/routers/`` is a subpackage already and stays as it is."""
API_TABLE: dict[str, str] = table(API_LAYOUT)

API_PACKAGES: dict[str, str] = {
    "web": "What the HTTP edge does around a router: request and response bodies, where bodies are parsed, the\n"
           "one error shape, the body-size and request-head limits, the dependencies (bearer token).",
    "jobs": "Jobs that outlive the server: the job manager (submit, cancel, recover), the SQLite store, its file\n"
            "checks and one-server lock, one row decoded (``JobRecord``).",
    "workers": "The bounded pool of worker processes: a task as the pool holds it, what runs inside a worker,\n"
               "the server's handle on one worker process, ``TaskSpec`` (one validated request).",
}

ROOT_DOCS: dict[str, str] = {
    "trainer": "lyapcert trainer: the paper's Algorithm 1 (guided learning of a controller and a Lyapunov network).\n"
               "\n"
               "``python -m trainer`` trains a distributed platoon controller ``pi`` (each vehicle's error state\n"
               "(2,) -> its acceleration [m/s^2]) together with a Lyapunov network ``V`` ((2N,) -> scalar), asking a\n"
               "verifier "
               "(the HTTP service, or the same verifier in-process) for worst-case counterexamples, and exports\n"
               "``lyapcert/v1`` certificates.  Importing this package does no work and does not import torch.\n"
               "\n"
               "Folders, one concern each (docs/trainer.md and docs/architecture.md have the tables): ``cli/`` (the\n"
               "command line), ``model/`` (the networks, the closed loops in torch, the linear starts, networks <->\n"
               "certificates), ``forms/`` (the network and the separable form of V, and what they share with the\n"
               "loop), ``learning/`` (the learner, the losses, the guide, the robust term, D, sampling, curriculum),\n"
               "``run/`` (the one training loop, the oracle, the verdict, ``state.pt``, ``checkpoint.json``, history,\n"
               "progress).  At the root: ``config`` (the typed options; the CLI's flags are derived from them) and\n"
               "the modules run as ``python -m trainer.<module>``: ``start_set``, ``perf_guide``, ``perf_certify``,\n"
               "``perf_separable``, ``robust_set``, ``separable``, ``impulse_storage``.",
    "api": "The lyapcert verification service: ``lyapcert/v1`` certificates in over HTTP, verification reports out.\n"
           "\n"
           "Layout (FastAPI's larger-application shape; HTTP ends in ``api/``, nothing here solves anything):\n"
           "\n"
           "* ``settings``  typed settings from flags and ``LYAPCERT_API_*`` environment variables\n"
           "* ``app``       the app factory; its lifespan builds the worker pool and the job store\n"
           "* ``routers/``  one router per resource: health, schema, verify, jobs, and the offline docs pages\n"
           "* ``web/``      the HTTP edge: bodies (``schemas``), where they are parsed (``parsing``), the one\n"
           "  error shape (``errors``), the body-size and request-head limits (``limits``), dependencies (``deps``)\n"
           "* ``jobs/``     jobs that outlive the server: ``manager`` (submit, cancel, recover), the SQLite\n"
           "  ``store``, its path checks and lock (``store_file``), one row decoded (``job_record``)\n"
           "* ``workers/``  the bounded ``pool`` of worker processes, ``pool_task``, the server's handle on one\n"
           "  worker process (``worker_process``), what runs inside it (``worker``), ``TaskSpec`` (``tasks``)\n"
           "* ``testing``   ``serve()``: a real server in a subprocess for tests\n"
           "\n"
           "Importing this package does no work; ``python -m api`` starts the server.",
}
"""The docstring of the package's own ``__init__.py`` after the moves (written where that file holds only its
docstring; otherwise left for a person)."""
