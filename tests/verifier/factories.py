"""Small certificates for the verifier tests: random ones (seeded) and linear platoons with a robust set."""

from __future__ import annotations

import numpy as np

from verifier.model.certificate import Certificate


def random_layers(rng: np.random.Generator, sizes: list[int], bias: bool, scale: float = 1.0,
                  mirror: bool = False) -> list[dict]:
    """Random layers; ``mirror`` makes every hidden layer's second half the negation of its first half
    (pairs ``sigma(z), sigma(-z)``, which the encoder gives shared phase binaries)."""
    layers = []
    for k, (i, o) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        W = rng.normal(size=(o, i)) * scale / np.sqrt(i)
        if mirror and k < len(sizes) - 2 and o % 2 == 0:
            W[o // 2:] = -W[: o // 2]
        layers.append({"weight": W.tolist(), "bias": (rng.normal(size=o) * 0.1).tolist() if bias else None})
    return layers


def random_certificate(
    seed: int,
    system: dict | None = None,
    hidden: int = 4,
    box: float = 1.0,
    v_bias: bool = False,
    c_bias: bool = True,
    clamp: float = 0.5,
    slope: float = 0.1,
    eps1: float = 0.01,
    eps2: float = 0.01,
    mirror: bool = False,
) -> Certificate:
    """A random certificate: V and pi with two hidden layers of ``hidden`` neurons."""
    rng = np.random.default_rng(seed)
    system = system or {"kind": "platoon", "vehicles": 1, "dt": 0.1}
    if system["kind"] == "platoon":
        n, c_in, c_out = 2 * system["vehicles"], 2, 1
    else:
        n, c_in, c_out = len(system["A"]), len(system["A"]), len(system["B"][0])
    act = {"kind": "leaky_relu", "negative_slope": slope}
    doc = {
        "system": system,
        "lyapunov": {"activation": act, "layers": random_layers(rng, [n, hidden, hidden, 1], v_bias, mirror=mirror)},
        "controller": {
            "activation": act,
            "layers": random_layers(rng, [c_in, hidden, hidden, c_out], c_bias, scale=2.0, mirror=mirror),
            "output_bounds": {"lower": [-clamp] * c_out, "upper": [clamp] * c_out},
        },
        "region": {"lower": [-box] * n, "upper": [box] * n},
        "eps1": eps1,
        "eps2": eps2,
    }
    return Certificate.model_validate(doc)


LINEAR_2D = {"kind": "linear", "A": [[1.0, 0.1], [-0.05, 0.95]], "B": [[0.0], [0.1]]}


def linear_platoon_doc(n: int, k, dt: float, a_max: float, half: list[float], robust_set: dict,
                       clamp: float = 1000.0, **system: float) -> dict:
    """A platoon document (N = n, dt [s], leader ``|a_0| <= a_max`` [m/s^2], ``system``'s further fields) with
    the linear law ``u = k . z`` (k (2,)) clamped to +-clamp [m/s^2], V = ||x||_1 (ReLUs of x and -x summed),
    eps1 0.5, eps2 0.01, the box ``[-half, half]`` (half (2N,)) and ``robust_set`` as given."""
    lower = [-v for v in half]
    return {
        "system": {"kind": "platoon", "vehicles": n, "dt": dt, "leader_accel_max": a_max, **system},
        "lyapunov": {"activation": {"kind": "leaky_relu", "negative_slope": 0.0},
                     "layers": [{"weight": np.vstack([np.eye(2 * n), -np.eye(2 * n)]).tolist(), "bias": None},
                                {"weight": [[1.0] * (4 * n)], "bias": None}]},
        "controller": {"activation": {"kind": "leaky_relu", "negative_slope": 0.0},
                       "layers": [{"weight": [list(k)], "bias": None}],
                       "output_bounds": {"lower": [-clamp], "upper": [clamp]}},
        "region": {"lower": lower, "upper": [-v for v in lower]},
        "eps1": 0.5, "eps2": 0.01,
        "robust_set": robust_set,
    }
