"""lyapcert trainer: the paper's Algorithm 1 (guided learning of a controller and a Lyapunov network).

``python -m trainer`` trains a distributed platoon controller ``pi`` (each vehicle's error state (2,) ->
its acceleration [m/s^2]) together with a Lyapunov network ``V`` ((2N,) -> scalar), asking a verifier
(the HTTP service, or the same verifier in-process) for worst-case counterexamples, and exports
``lyapcert/v1`` certificates.  Importing this package does no work and does not import torch.

Modules, one job each: ``config`` (typed options), ``linear_init`` (closed-form linear controller and
l1-norm Lyapunov weights), ``models`` (torch networks), ``dynamics`` (torch error dynamics, paper eq. 5),
``losses`` (L_V, L_pi), ``sampling`` (box points, sampled checks), ``dataset`` (the set D),
``curriculum`` (box growth), ``export`` (networks <-> certificate), ``oracle`` (HTTP / in-process
verifier with retries), ``history`` (history.csv, verification.png), ``state`` (resume), ``loop``
(Algorithm 1), ``cli`` (the command line).
"""
