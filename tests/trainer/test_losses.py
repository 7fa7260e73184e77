"""Losses: gradients reach both networks; hinges vanish where the conditions hold with margin."""

from __future__ import annotations

import torch

from trainer.config import LossConfig
from trainer.learning.losses import clamp_headroom_loss, guide_loss, lyapunov_loss
from trainer.model.dynamics import PlatoonDynamics
from trainer.model.linear_init import controller_layers, l1_lyapunov, lyapunov_layers
from trainer.model.models import DTYPE, ControllerNet, LyapunovNet


def test_gradients_flow_to_both_networks():
    torch.manual_seed(0)
    V, pi = LyapunovNet(4, 8, 0.1), ControllerNet(8, 0.1, bias=True, u_max=3.0)
    dyn = PlatoonDynamics(2, 0.1)
    x = torch.empty(128, 4, dtype=DTYPE).uniform_(-1, 1)
    cfg = LossConfig()
    loss = lyapunov_loss(V, pi, dyn, x, 0.01, 0.01, cfg) + guide_loss(pi, dyn, x, cfg)
    loss.backward()
    for name, net in (("V", V), ("pi", pi)):
        grads = [p.grad for p in net.parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
    # L_V alone reaches the controller too (through V(f(x)))
    pi.zero_grad()
    lyapunov_loss(V, pi, dyn, x, 0.01, 0.01, cfg).backward()
    assert sum(float(p.grad.abs().sum()) for p in pi.parameters()) > 0


def test_lyapunov_loss_is_zero_for_the_linear_start():
    V, pi = LyapunovNet(4, 8, 0.1), ControllerNet(8, 0.1, bias=False, u_max=3.0)
    V.set_weights(lyapunov_layers(l1_lyapunov(2, 0.1).T, 8, 0.1))
    pi.set_weights(controller_layers((1.0, 2.0), 8, 0.1))
    x = torch.empty(512, 4, dtype=DTYPE).uniform_(-1, 1)
    dyn = PlatoonDynamics(2, 0.1)
    assert lyapunov_loss(V, pi, dyn, x, 0.01, 0.01, LossConfig()).item() == 0.0
    assert clamp_headroom_loss(pi, x.reshape(-1, 2) * 0.9, LossConfig()).item() == 0.0
    assert clamp_headroom_loss(pi, x.reshape(-1, 2) * 3.0, LossConfig()).item() > 0.0


def test_guide_loss_penalises_closing_in_on_the_predecessor():
    pi = ControllerNet(8, 0.1, bias=False, u_max=3.0)
    with torch.no_grad():
        for p in pi.parameters():
            p.zero_()
    dyn = PlatoonDynamics(1, 0.1)
    cfg = LossConfig(w_accel=0.0, w_jerk=0.0, w_stab=0.0)
    far = torch.tensor([[0.0, 0.0]], dtype=DTYPE)
    close = torch.tensor([[-0.6, -1.0]], dtype=DTYPE)  # gap 0.15 m and closing at 1 m/s
    assert guide_loss(pi, dyn, far, cfg).item() == 0.0
    assert guide_loss(pi, dyn, close, cfg).item() > 0.0
