"""trainer.robust_product and trainer.forms.vehicle_polytopes / vehicle_chain (issue 30): product-set design,
checked against the definition (vertices of a linear loop, worst-case input sequences, sampling, the chain)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from trainer.forms.vehicle_chain import ChainSpec, build, largest_a_max, largest_start_scale, unit_polygon
from trainer.forms.vehicle_polytopes import VehicleLoop, directions, fixed_point, polygon
from trainer.robust_product import main, read_setting
from verifier.compiled.problem import CompiledNetwork
from verifier.model.certificate import ControllerNetwork

ROOT = Path(__file__).resolve().parents[2]
PERF = ROOT / "checkpoints" / "perf_n1_sep_n2.json"
DT = 0.1


def linear_loop(k: tuple[float, float], clamp: float | None = None) -> VehicleLoop:
    doc: dict = {"layers": [{"weight": [list(k)], "bias": None}]}
    if clamp is not None:
        doc["output_bounds"] = {"lower": [-clamp], "upper": [clamp]}
    return VehicleLoop(CompiledNetwork.from_model(ControllerNetwork.model_validate(doc)), DT)


def closed_loop(k: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    F = np.array([[1.0, DT], [-DT * k[0], 1.0 - DT * k[1]]])
    return F, np.array([0.0, DT])


@pytest.mark.parametrize("k", [(1.0, 2.0), (0.89, 6.4)])
def test_a_linear_loop_polygon_is_invariant_at_its_vertices(k: tuple[float, float]) -> None:
    """For u = k . z the image of P is the hull of its vertices' images: invariance checked exactly there."""
    loop = linear_loop(k)
    C = directions(32, (2.0, 2.0))
    lam = 1.0 - 1e-5
    b = fixed_point(loop, C, -1.0, 1.0, lam=lam)
    F, B = closed_loop(k)
    V = polygon(C, b)
    assert np.all(b * (1 + 1e-9) >= V @ C.T)  # the vertices are P's
    for w in (-1.0, 1.0):
        img = V @ F.T + w * B
        assert np.all(img @ C.T <= lam * b * (1.0 + 1e-7))  # inside lam * P (up to the iteration's tolerance)
    # the least such polygon: it is reached by worst-case input sequences (the mRPI's support), so each
    # offset is at least the support sum_t |c F^t B| and the polygon is not much larger on these directions
    G = [B]
    for _ in range(3000):
        G.append(F @ G[-1])
    mrpi = np.abs(C @ np.array(G).T).sum(axis=1)
    assert np.all(b >= mrpi * (1.0 - 1e-6))
    assert np.max(b / mrpi) < 1.6
    # the steady state of a constant w = 1 (e_p = 1 / k_p, e_v = 0) lies in P
    assert np.all(C @ np.array([1.0 / k[0], 0.0]) <= b)


def test_the_network_support_is_exact_against_sampling() -> None:
    """perf_n1's network: h(b) from the cell vertices bounds every sampled point and is attained."""
    setting = read_setting(PERF)
    loop = setting.loop
    C = directions(16, (2.0, 2.0))
    b = fixed_point(VehicleLoop(loop.net, DT, clamp=False), C, -1.0, 1.0)
    V = polygon(C, b)
    rng = np.random.default_rng(0)
    lo, hi = V.min(axis=0), V.max(axis=0)
    Z = rng.uniform(lo, hi, size=(200000, 2))
    Z = Z[np.all(b >= Z @ C.T, axis=1)]
    Z = np.vstack([Z, V, 0.7 * V[:-1] + 0.3 * V[1:]])
    raw = VehicleLoop(loop.net, DT, clamp=False)
    h = raw.support(C, b, -1.0, 1.0)
    sampled = np.max(np.maximum((raw.step(Z, -1.0)) @ C.T, raw.step(Z, 1.0) @ C.T), axis=0)
    assert np.all(sampled <= h + 1e-9)
    assert np.all(h - sampled <= 0.02 * b)
    assert np.all(h <= b)  # invariant


def test_the_scaled_chain_follows_its_formula_and_matches_per_vehicle() -> None:
    """r_1 = max(a (1 + delta), sigma_1), r_i = max(U r_(i-1) (1 + delta), sigma_i); for a linear (odd)
    controller the per-vehicle chain at s = 0 builds the same polygons."""
    loop = linear_loop((0.3, 10.0), clamp=5.0)
    C = directions(32, (1.0, 0.06))  # uniform in the loop's own aspect (e_p = w / k_p at rest)
    hw = np.full((4, 2), 0.45)
    spec = ChainSpec(a_max=0.01, start_scale=0.0, half_widths=hw, delta=1e-3)
    unit = unit_polygon(loop, C, spec.lam)
    U = np.max(np.abs(VehicleLoop(loop.net, DT, clamp=False).command_range(C, unit)))
    scaled = build(loop, C, spec, "scaled", unit)
    assert scaled.fits, scaled.failure
    r = scaled.offsets[:, 0] / unit[0]
    expected = [0.01 * 1.001]
    for _ in range(3):
        expected.append(U * expected[-1] * 1.001)
    assert np.allclose(r, expected, rtol=1e-12)
    assert np.allclose(scaled.offsets, np.outer(r, unit), rtol=1e-12)
    per = build(loop, C, spec, "per_vehicle")
    assert per.fits
    assert np.allclose(per.offsets, scaled.offsets, rtol=1e-6)
    # a start scale puts sigma in charge: s * box inside every P_i
    s = 0.5 * largest_start_scale(loop, C, spec, "scaled", unit=unit).start_scale
    chain = build(loop, C, ChainSpec(a_max=0.01, start_scale=s, half_widths=hw), "scaled", unit)
    corners = s * np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * 0.45
    for b in chain.offsets:
        assert np.all(corners @ C.T <= b * (1 + 1e-12))


@pytest.mark.parametrize("mode", ["per_vehicle", "scaled"])
def test_the_largest_a_max_at_start_scale_zero(mode: str) -> None:
    """a_max = s = 0 is the point {0} (no polygon with offsets > 0): the search starts above it; the
    largest a_max's chain fits and twice it does not."""
    loop = linear_loop((0.3, 10.0), clamp=5.0)
    C = directions(16, (1.0, 0.06))
    spec = ChainSpec(a_max=0.0, start_scale=0.0, half_widths=np.full((2, 2), 0.45))
    chain = largest_a_max(loop, C, spec, mode)
    assert chain.fits and chain.spec.a_max > 0.0
    assert not build(loop, C, ChainSpec(2.0 * chain.spec.a_max, 0.0, spec.half_widths), mode).fits


def test_a_chain_that_leaves_the_box_says_so() -> None:
    loop = linear_loop((0.3, 10.0), clamp=5.0)
    C = directions(16, (0.45, 0.45))
    chain = build(loop, C, ChainSpec(a_max=1.0, start_scale=0.0, half_widths=np.full((2, 2), 0.45)), "scaled")
    assert not chain.fits and "outside vehicle 1's box" in chain.failure


def _write(tmp_path: Path, doc: dict) -> Path:
    path = tmp_path / "cert.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("case", ["missing", "linear", "sublevel", "negative", "gap_without_headway"])
def test_bad_input_is_one_line_exit_2(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      caplog: pytest.LogCaptureFixture) -> None:
    doc = json.loads(PERF.read_text())
    path, flags = PERF, ["--a-max", "1"]
    if case == "missing":
        path = tmp_path / "nope.json"
    elif case == "linear":
        doc["system"] = {"kind": "linear", "A": [[0.5]], "B": [[1.0]]}
        path = _write(tmp_path, doc)
    elif case == "sublevel":
        path = ROOT / "checkpoints" / "start_n2.json"
    elif case == "negative":
        flags = ["--a-max", "-1"]
    else:
        flags += ["--min-gap", "0.25"]
    assert main([str(path), *flags, "--no-verify", "--out", str(tmp_path / "out.json")]) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and errors[0].startswith("error: ") and "\n" not in errors[0]
    assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists()


@pytest.mark.slow
def test_a_designed_certificate_verifies(tmp_path: Path) -> None:
    """The tool's certificate passes the verifier's product-set claim (robust_set_invariance, _in_box) with
    the design's start scale (perf_n1's network, N = 2, the scaled chain)."""
    out = tmp_path / "robust.json"
    assert main([str(PERF), "--start-scale", "0.01", "--mode", "scaled", "--facets", "16", "--gain-facets", "4",
                 "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    meta = doc["metadata"]["robust_product"]
    assert doc["metadata"]["verified"] is True
    assert meta["verify"]["conditions"]["robust_set_invariance"] == "verified"
    assert meta["verify"]["conditions"]["robust_set_in_box"] == "verified"
    assert meta["verify"]["guarantee"]["start_scale"] >= 0.01 * (1 - 1e-6)
    assert doc["system"]["leader_accel_max"] == meta["a_max"] > 0.0


def _controller(doc: dict):
    """The certificate's controller from its JSON alone (leaky ReLU layers, then the clamp): (k, 2) -> (k,)."""
    net = doc["controller"]
    slope = net["activation"]["negative_slope"] if net["activation"]["kind"] == "leaky_relu" else 0.0
    layers = [(np.array(L["weight"]), np.zeros(len(L["weight"])) if L.get("bias") is None else np.array(L["bias"]))
              for L in net["layers"]]
    lo, hi = net["output_bounds"]["lower"][0], net["output_bounds"]["upper"][0]

    def pi(Z: np.ndarray) -> np.ndarray:
        Y = Z
        for k, (W, b) in enumerate(layers):
            Y = Y @ W.T + b
            if k < len(layers) - 1:
                Y = np.maximum(Y, slope * Y)
        return np.clip(Y[:, 0], lo, hi)

    return pi


def _sample_polygon(C: np.ndarray, b: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    V = polygon(C, b)
    Z = rng.uniform(V.min(axis=0), V.max(axis=0), size=(4 * n, 2))
    Z = Z[np.all(b >= Z @ C.T, axis=1)][:n]
    t = rng.uniform(size=(n, 1))
    k = rng.integers(len(V), size=n)
    return np.vstack([Z, V, t * V[k] + (1 - t) * V[(k + 1) % len(V)]])  # inside, vertices, edges


@pytest.mark.slow
@pytest.mark.parametrize("name", ["robust_perf_n2", "robust_perf_n3", "robust_perf_n5", "robust_perf_hw5",
                                  "robust_lin_hw5"])
def test_committed_product_sets_hold_at_samples(name: str) -> None:
    """Independent of the verifier and of the design code's support: from the JSON alone, sampled states of
    every P_i (inside, vertices, edges) and sampled predecessor commands (a_0 = +-a_max, pi over P_(i-1))
    map into P_i, and every P_i lies in its box."""
    doc = json.loads((ROOT / "checkpoints" / f"{name}.json").read_text())
    C = np.array(doc["robust_set"]["facets"])
    offsets = np.array(doc["robust_set"]["offsets"])
    a_max = doc["system"]["leader_accel_max"]
    hw = np.array(doc["region"]["upper"]).reshape(-1, 2)
    pi = _controller(doc)
    rng = np.random.default_rng(5)
    A, B = np.array([[1.0, DT], [0.0, 1.0]]), np.array([0.0, DT])
    prev_u = np.array([-a_max, a_max])
    for i, b in enumerate(offsets):
        assert np.all(np.abs(polygon(C, b)) <= hw[i])
        Z = _sample_polygon(C, b, 20000, rng)
        u = pi(Z)
        w = np.concatenate([prev_u[:2], rng.choice(prev_u, size=len(Z))])
        for ws in (np.full(len(Z), w.min()), np.full(len(Z), w.max()), w[2:]):
            nxt = Z @ A.T + np.outer(ws - u, B)
            assert np.max(nxt @ C.T - b) <= 1e-12 * np.max(b), f"{name}: vehicle {i + 1} leaves its polygon"
        prev_u = np.concatenate([[u.min(), u.max()], rng.choice(u, size=64)])


def test_a_refused_design_is_stepped_down(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the verifier refuses, the searched number is lowered by 1%, then 2%, ... and re-verified; the
    file keeps every try (the verifier stubbed: refuse twice, then accept)."""
    import trainer.robust_product as rp

    answers = iter([False, False, True])
    monkeypatch.setattr(rp, "verify_doc", lambda doc: (v := next(answers), {"verified": v}))
    out = tmp_path / "robust.json"
    assert main([str(PERF), "--start-scale", "0.01", "--mode", "scaled", "--facets", "16", "--gain-facets", "4",
                 "--out", str(out)]) == 0
    meta = json.loads(out.read_text())["metadata"]["robust_product"]
    a = [t["a_max"] for t in meta["verify_tries"]]
    assert len(a) == 3 and a[1] == pytest.approx(0.99 * a[0]) and a[2] == pytest.approx(0.98 * a[1])
    assert meta["a_max"] == a[2] and json.loads(out.read_text())["system"]["leader_accel_max"] == a[2]
