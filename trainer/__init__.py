"""lyapcert trainer: the paper's Algorithm 1 (guided learning of a controller and a Lyapunov network).

``python -m trainer`` trains a distributed platoon controller ``pi`` (each vehicle's error state
(2,) -> its acceleration [m/s^2]) together with a Lyapunov network ``V`` ((2N,) -> scalar), asking a
verifier (the HTTP service, or the same verifier in-process) for worst-case counterexamples, and exports
``lyapcert/v1`` certificates.  Importing this package does no work and does not import torch.

Folders, one concern each (docs/trainer.md and docs/architecture.md have the tables): ``cli/`` (the
command line), ``model/`` (the networks, the closed loops in torch, the linear starts, networks <->
certificates), ``forms/`` (the network and the separable form of V, and what they share with the
loop), ``learning/`` (the learner, the losses, the guide, the robust term, D, sampling, curriculum),
``run/`` (the one training loop, the oracle, the verdict, ``state.pt``, ``checkpoint.json``, history,
progress).  At the root: ``config`` (the typed options; the CLI's flags are derived from them) and
the modules run as ``python -m trainer.<module>``: ``start_set``, ``perf_guide``, ``perf_certify``,
``perf_separable``, ``robust_set``, ``robust_product``, ``separable``, ``impulse_storage``.
"""
