"""lyapcert trainer: the paper's Algorithm 1 (guided learning of a controller and a Lyapunov network).

``python -m trainer`` trains a distributed platoon controller ``pi`` (each vehicle's error state (2,) ->
its acceleration [m/s^2]) together with a Lyapunov network ``V`` ((2N,) -> scalar), asking a verifier
(the HTTP service, or the same verifier in-process) for worst-case counterexamples, and exports
``lyapcert/v1`` certificates.  Importing this package does no work and does not import torch.

Modules, one job each (docs/trainer.md has the table): ``config`` (typed options; the CLI's flags are
derived from them), ``cli`` (the command line), ``cli_config`` (flags and TOML to a config), ``models``
(torch networks, ``models.build``),
``linear_init`` (closed-form linear controller and l1-norm Lyapunov weights), ``dynamics`` (torch error
dynamics, paper eq. 5), ``losses`` (L_V, L_pi, L_clamp), ``learner`` (loss assembly, inner loop,
``train(D)``), ``outcome`` (per-condition outcomes, the verdict rule), ``state`` (``state.pt``, resume),
``checkpoint`` (export, atomic writes), ``sampling`` (box points, sampled checks), ``dataset`` (the set D),
``curriculum`` (box growth), ``export`` (networks <-> certificate), ``oracle`` (HTTP / in-process
verifier), ``history`` (history.csv, verification.png), ``progress`` (the display), ``loop`` (the one
training loop, for both forms of V), ``form_types`` (what the loop and the forms share),
``network_form`` (Algorithm 1's episode), ``separable_form``,
``separable_nets``, ``separable_writes``, ``separable_state`` (the separable form of V).
"""
