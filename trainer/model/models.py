"""The torch networks: the Lyapunov network V and the clamped controller pi (float64 throughout).

Layout matches ``lyapcert/v1`` (PyTorch's ``weight [out][in]``): two hidden layers with leaky ReLU,
a linear output layer.  V has no biases, so V(0) = 0.  The controller's forward pass subtracts its own
value at 0 before the clamp, ``pi(x) = clamp(net(x) - net(0), -u_max, u_max)``, which is exactly what
the export folds into the last bias, so pi(0) = 0 in training and in the certificate alike.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from trainer.config import TrainConfig
from trainer.model.linear_init import controller_layers, l1_lyapunov, lyapunov_layers
from trainer.model.linear_plant import plant_start
from verifier.compiled.linear import linear_network_weights
from verifier.model.certificate import PlatoonSystem
from verifier.model.certificate_io import load_certificate

log = logging.getLogger(__name__)

DTYPE = torch.float64


class LeakyMLP(nn.Module):
    """``in -> hidden -> hidden -> out`` with leaky ReLU after the two hidden layers."""

    def __init__(self, n_in: int, hidden: int, n_out: int, negative_slope: float, bias: bool):
        super().__init__()
        self.negative_slope = negative_slope
        self.layers = nn.ModuleList(
            [
                nn.Linear(n_in, hidden, bias=bias, dtype=DTYPE),
                nn.Linear(hidden, hidden, bias=bias, dtype=DTYPE),
                nn.Linear(hidden, n_out, bias=bias, dtype=DTYPE),
            ]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (batch, in) -> (batch, out)."""
        for k, layer in enumerate(self.layers):
            x = layer(x)
            if k < len(self.layers) - 1:
                x = nn.functional.leaky_relu(x, self.negative_slope)
        return x

    def set_weights(self, weights: list[np.ndarray], biases: list[np.ndarray] | None = None) -> None:
        """Copy float64 arrays into the layers (biases default to zero)."""
        with torch.no_grad():
            for k, layer in enumerate(self.layers):
                layer.weight.copy_(torch.as_tensor(weights[k], dtype=DTYPE))
                if layer.bias is not None:
                    b = np.zeros(layer.out_features) if biases is None else biases[k]
                    layer.bias.copy_(torch.as_tensor(b, dtype=DTYPE))

    def arrays(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """The layers as float64 ``(W (out, in), b (out,) or None)``."""
        out = []
        for layer in self.layers:
            W = layer.weight.detach().cpu().numpy().astype(np.float64)
            b = None if layer.bias is None else layer.bias.detach().cpu().numpy().astype(np.float64)
            out.append((W, b))
        return out


def derived_forward(weights: list[torch.Tensor], negative_slope: float, x: torch.Tensor) -> torch.Tensor:
    """The two-hidden-layer bias-free forward pass with the given (derived) weights: (batch,)."""
    W1, W2, W3 = weights
    y = nn.functional.leaky_relu(x @ W1.T, negative_slope)
    y = nn.functional.leaky_relu(y @ W2.T, negative_slope)
    return (y @ W3.T)[:, 0]


def copy_weights(layers: nn.ModuleList, weights: list[torch.Tensor]) -> None:
    """Write derived weights into the exported layers (no gradient)."""
    with torch.no_grad():
        for layer, W in zip(layers, weights, strict=True):
            if layer.weight is not W:
                layer.weight.copy_(W)


class LyapunovNet(LeakyMLP):
    """V: (batch, 2N) -> (batch,), bias-free."""

    def __init__(self, n_state: int, hidden: int, negative_slope: float):
        super().__init__(n_state, hidden, 1, negative_slope, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x)[:, 0]


class L1LyapunovNet(LyapunovNet):
    """V = ||T x||_1 as a tied leaky-ReLU network: only ``T`` (m, 2N) is trained.

    The three layers are derived from T (see ``trainer.model.linear_init.lyapunov_layers``): first ``[T; -T; 0]``,
    second adds each pair ``sigma(z) + sigma(-z) = (1 - a) |z| >= 0``, output ``1 / (1 - a)``.  Training
    keeps the structure, so the exported V stays a norm whose second-layer neurons are provably active,
    and the verifier's MILPs stay as small as at the start.  Needs ``hidden >= 2 m``.
    """

    def __init__(self, n_state: int, hidden: int, negative_slope: float, rows: int | None = None):
        super().__init__(n_state, hidden, negative_slope)
        rows = n_state if rows is None else rows
        if hidden < 2 * rows:
            raise ValueError(
                f"V = ||T x||_1 with T of {rows} rows needs {2 * rows} neurons per hidden layer, got {hidden} "
                f"(pass --lyapunov-hidden {2 * rows})"
            )
        for layer in self.layers:
            layer.weight.requires_grad_(False)
        self.T = nn.Parameter(torch.randn(rows, n_state, dtype=DTYPE) / n_state)
        self._sync()

    def _derived(self) -> list[torch.Tensor]:
        m, n = self.T.shape
        h = self.layers[0].out_features
        zeros = self.T.new_zeros(h - 2 * m, n)
        W1 = torch.cat([self.T, -self.T, zeros])
        W2 = self.T.new_zeros(h, h)
        idx = torch.arange(m)
        W2[idx, idx] = 1.0
        W2[idx, m + idx] = 1.0
        W3 = self.T.new_zeros(1, h)
        W3[0, :m] = 1.0 / (1.0 - self.negative_slope)
        return [W1, W2, W3]

    def _sync(self) -> None:
        copy_weights(self.layers, self._derived())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return derived_forward(self._derived(), self.negative_slope, x)

    def set_weights(self, weights: list[np.ndarray], biases: list[np.ndarray] | None = None) -> None:
        """Take T from a first layer ``[T; -T; ...]`` (the form this class exports)."""
        m = self.T.shape[0]
        with torch.no_grad():
            self.T.copy_(torch.as_tensor(np.asarray(weights[0])[:m], dtype=DTYPE))
        self._sync()

    def arrays(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        self._sync()
        return super().arrays()


class ControllerNet(LeakyMLP):
    """pi: each vehicle's error state (batch, 2) [m, m/s] -> acceleration (batch,) [m/s^2], clamped; for an own
    linear system (``trainer.model.linear_plant``) the state (batch, n) -> the inputs (batch, m), (batch,) if m = 1."""

    def __init__(self, hidden: int, negative_slope: float, bias: bool, u_max: float, shape: tuple[int, int] = (2, 1)):
        super().__init__(shape[0], hidden, shape[1], negative_slope, bias=bias)
        self.u_max = u_max

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        """``net(x) - net(0)`` before the clamp: (batch,) for one output, else (batch, m)."""
        out = super().forward(x)
        if self.layers[0].bias is not None:
            out = out - super().forward(torch.zeros(1, x.shape[1], dtype=x.dtype))
        return out[:, 0] if out.shape[1] == 1 else out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.raw(x), -self.u_max, self.u_max)


class MirroredControllerNet(ControllerNet):
    """A bias-free controller whose hidden layers come in exact mirrored pairs: hidden neuron ``i + h/2``
    has the negated weights of neuron ``i`` (layer 1 ``[W1; -W1]``, layer 2 ``[W2; -W2]``; the output
    layer is free).  A pair gives ``sigma(z)`` and ``sigma(-z)``, so it loses nothing against a free layer
    of half the width, and the verifier gives each pair one shared phase binary (exact negatives only:
    a free network that is merely close to mirrored gets none).  Needs an even ``hidden``.
    """

    def __init__(self, hidden: int, negative_slope: float, u_max: float):
        if hidden % 2:
            raise ValueError(f"a mirrored controller needs an even number of neurons, got {hidden}")
        super().__init__(hidden, negative_slope, False, u_max)
        for layer in self.layers[:2]:
            layer.weight.requires_grad_(False)
        half = hidden // 2
        self.W1 = nn.Parameter(torch.randn(half, 2, dtype=DTYPE) / 2.0)
        self.W2 = nn.Parameter(torch.randn(half, hidden, dtype=DTYPE) / hidden)
        self._sync()

    def _derived(self) -> list[torch.Tensor]:
        return [torch.cat([self.W1, -self.W1]), torch.cat([self.W2, -self.W2]), self.layers[2].weight]

    def _sync(self) -> None:
        copy_weights(self.layers, self._derived())

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        return derived_forward(self._derived(), self.negative_slope, x)

    def set_weights(self, weights: list[np.ndarray], biases: list[np.ndarray] | None = None) -> None:
        """Take weights whose hidden neurons come in mirrored pairs, either ``(j, j + h/2)`` (this class's
        own layout, as exported) or ``(2j, 2j + 1)`` (the linear start's layout, zero rows included, moved to
        ``(j, j + h/2)``)."""
        h = self.layers[0].out_features
        half = h // 2
        W1, W2, W3 = (np.asarray(w, dtype=np.float64) for w in weights)
        if biases is not None and any(b is not None and np.any(b != 0.0) for b in biases):
            raise ValueError("a mirrored controller has no biases")
        if not (np.array_equal(W1[half:], -W1[:half]) and np.array_equal(W2[half:], -W2[:half])):
            perm = np.empty(h, dtype=int)
            perm[:half] = np.arange(0, h, 2)
            perm[half:] = np.arange(1, h, 2)
            W1, W2, W3 = W1[perm], W2[perm][:, perm], W3[:, perm]
        if not (np.array_equal(W1[half:], -W1[:half]) and np.array_equal(W2[half:], -W2[:half])):
            raise ValueError("the weights are not in mirrored pairs (j, j + h/2) or (2j, 2j + 1)")
        with torch.no_grad():
            self.W1.copy_(torch.as_tensor(W1[:half], dtype=DTYPE))
            self.W2.copy_(torch.as_tensor(W2[:half], dtype=DTYPE))
            self.layers[2].weight.copy_(torch.as_tensor(W3, dtype=DTYPE))
        self._sync()

    def arrays(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        self._sync()
        return super().arrays()


@dataclass
class Networks:
    """The trained pair: ``V`` ((batch, 2N) -> (batch,)) and ``pi`` ((batch, 2) -> (batch,) [m/s^2])."""

    V: LyapunovNet
    pi: ControllerNet

    def parameters(self) -> list[nn.Parameter]:
        """Every trainable parameter, V's first (the optimiser's order)."""
        return list(self.V.parameters()) + list(self.pi.parameters())


LYAPUNOV_FORMS: dict[str, Callable[[TrainConfig], LyapunovNet]] = {
    "l1": lambda cfg: L1LyapunovNet(cfg.state_dim, cfg.lyapunov_hidden, cfg.nets.negative_slope),
    "mlp": lambda cfg: LyapunovNet(cfg.state_dim, cfg.lyapunov_hidden, cfg.nets.negative_slope),
}
"""V's forms (``NetworkConfig.lyapunov_form``): a new form is one entry here (and its linear start below)."""


def build_controller(cfg: TrainConfig) -> ControllerNet:
    """The clamped controller of ``cfg.nets`` (free or mirrored), PyTorch's initial weights."""
    nets = cfg.nets
    if nets.mirrored_controller:
        return MirroredControllerNet(nets.hidden, nets.negative_slope, nets.u_max)
    return ControllerNet(nets.hidden, nets.negative_slope, nets.controller_bias, nets.u_max, cfg.controller_shape)


def linear_start(cfg: TrainConfig, networks: Networks) -> None:
    """Write the closed-form start into ``networks``: u = k^T x_i and V = ||T x||_1 (``trainer.model.linear_init``),
    plus ``init_noise`` relative noise (torch's RNG)."""
    nets = cfg.nets
    if cfg.plant is not None:  # an own linear system: the LQR start (trainer.model.linear_plant)
        K, lin = plant_start(cfg.plant, cfg.eps1)
        log.info("linear init (LQR): K = %s, ||T M T^-1||_1 = %.4f, V >= %.4f ||x||_1", np.round(K, 4).tolist(),
                 lin.contraction, lin.positivity)
        pi_layers = linear_network_weights(K, nets.negative_slope, hidden_layers=2, width=nets.hidden)
        reach = float(np.max(np.abs(K) @ np.maximum(np.abs(cfg.box_lower), np.abs(cfg.box_upper))))
        if reach > nets.u_max:
            log.warning("the LQR start needs |u| up to %.3g on the target box, the clamp is +-%g: it saturates "
                        "there (give SYSTEM.json an output_bounds, or --u-max, that the system needs)", reach,
                        nets.u_max)
    else:
        lin = l1_lyapunov(cfg.vehicles, cfg.dt, nets.gains, target=nets.contraction_target, eps1=cfg.eps1)
        log.info("linear init: k = %s, ||T M T^-1||_1 = %.4f, V >= %.4f ||x||_1", nets.gains, lin.contraction,
                 lin.positivity)
        pi_layers = controller_layers(nets.gains, nets.hidden, nets.negative_slope)
    networks.V.set_weights(lyapunov_layers(lin.T, cfg.lyapunov_hidden, nets.negative_slope))
    networks.pi.set_weights(pi_layers)
    if nets.init_controller is not None:
        load_controller(networks.pi, cfg, nets.init_controller)
    if nets.init_noise > 0:
        with torch.no_grad():
            for p in networks.parameters():
                p.add_(nets.init_noise * p.abs().max() * torch.randn_like(p))


def load_controller(pi: ControllerNet, cfg: TrainConfig, path: str) -> None:
    """Copy the controller of the ``lyapcert/v1`` document at ``path`` into ``pi`` (``--init-controller``).

    It must have ``pi``'s architecture (``cfg.nets``: width, slope, biases or mirrored pairs) and the clamp
    ``[-u_max, u_max]``; a controller with biases is refused (the trainer's are bias-free unless
    ``--controller-bias``).  Raises ValueError naming the mismatch."""
    if not Path(path).is_file():
        raise ValueError(f"--init-controller {path}: no such file")
    try:
        cert = load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"--init-controller {path}: not a lyapcert/v1 document ({str(exc).splitlines()[0]})") from None
    if not isinstance(cert.system, PlatoonSystem):
        raise ValueError(f"--init-controller {path}: platoon only: it takes a platoon certificate's per-vehicle "
                         f"controller, and this certificate's system is {cert.system.kind} (an own linear system "
                         "trains from --system SYSTEM.json's LQR start)")
    net = cert.controller
    if net.activation.slope != cfg.nets.negative_slope:
        raise ValueError(f"--init-controller {path}: leaky-ReLU slope {net.activation.slope:g}, the run's is "
                         f"{cfg.nets.negative_slope:g} (--negative-slope)")
    bounds = net.output_bounds
    u_max = cfg.nets.u_max
    if bounds is None or list(bounds.lower) != [-u_max] or list(bounds.upper) != [u_max]:
        clamp = "none" if bounds is None else f"[{bounds.lower[0]:g}, {bounds.upper[0]:g}]"
        raise ValueError(f"--init-controller {path}: clamp {clamp}, the run's is +-{u_max:g} (--u-max)")
    arrays = net.arrays()
    shapes = [tuple(W.shape) for W, _ in arrays]
    expected = [tuple(layer.weight.shape) for layer in pi.layers]
    if shapes != expected:
        raise ValueError(f"--init-controller {path}: layer shapes {shapes}, the run's controller has {expected} "
                         "(--hidden)")
    if pi.layers[0].bias is None and any(b is not None and np.any(b != 0.0) for _, b in arrays):
        raise ValueError(f"--init-controller {path}: the controller has biases; pass --controller-bias")
    try:
        pi.set_weights([W for W, _ in arrays], [b for _, b in arrays])
    except ValueError as exc:
        raise ValueError(f"--init-controller {path}: {exc} (--mirrored-controller needs a mirrored one)") from None
    log.info("controller from %s", path)


def build(cfg: TrainConfig, start: bool = True) -> Networks:
    """V and pi of ``cfg`` (torch's RNG must be seeded by the caller).  ``start``: apply ``cfg.nets.init``
    (False when the weights come from a saved state anyway, e.g. on ``--resume``)."""
    form = cfg.nets.lyapunov_form
    if form not in LYAPUNOV_FORMS:
        raise ValueError(f"unknown lyapunov_form {form!r}; known: {', '.join(LYAPUNOV_FORMS)}")
    networks = Networks(V=LYAPUNOV_FORMS[form](cfg), pi=build_controller(cfg))
    if start and cfg.nets.init == "linear":
        linear_start(cfg, networks)
    return networks
