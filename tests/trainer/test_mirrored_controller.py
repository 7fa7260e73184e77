"""The mirrored controller: same function as the free one at the linear start, exact mirrored pairs
after training steps (what lets the verifier share phase binaries), gradients to every parameter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.model.linear_init import controller_layers
from trainer.model.models import ControllerNet, MirroredControllerNet


def test_linear_start_is_the_same_function():
    W = controller_layers((1.0, 2.0), 8, 0.1)
    mirrored, free = MirroredControllerNet(8, 0.1, 3.0), ControllerNet(8, 0.1, False, 3.0)
    mirrored.set_weights(W)
    free.set_weights(W)
    x = torch.randn(200, 2, dtype=torch.float64) * 2
    assert torch.allclose(mirrored(x), free(x), atol=1e-12)


@pytest.mark.slow
def test_pairs_stay_exact_negatives_after_training_steps():
    net = MirroredControllerNet(8, 0.1, 3.0)
    net.set_weights(controller_layers((1.0, 2.0), 8, 0.1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(5):
        x = torch.randn(64, 2, dtype=torch.float64)
        loss = (net(x) - torch.sin(x[:, 0])).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert net.W1.grad is not None and net.W2.grad is not None and net.layers[2].weight.grad is not None
    (W1, b1), (W2, b2), _ = net.arrays()
    assert b1 is None and b2 is None
    assert np.array_equal(W1[4:], -W1[:4]) and np.array_equal(W2[4:], -W2[:4])
    # the exported arrays are the network that ran
    x = torch.randn(50, 2, dtype=torch.float64)
    y = x.numpy()
    for k, (W, _) in enumerate(net.arrays()):
        y = y @ W.T
        if k < 2:
            y = np.maximum(y, 0.1 * y)
    assert np.allclose(np.clip(y[:, 0], -3, 3), net(x).detach().numpy(), atol=1e-12)


def test_odd_width_and_unmirrored_weights_are_refused():
    with pytest.raises(ValueError, match="even"):
        MirroredControllerNet(7, 0.1, 3.0)
    W = [np.ones((8, 2)), np.ones((8, 8)), np.ones((1, 8))]
    with pytest.raises(ValueError, match="mirrored pairs"):
        MirroredControllerNet(8, 0.1, 3.0).set_weights(W)
