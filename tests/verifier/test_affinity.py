"""verifier.compiled.affinity against closed forms: |e_p| (best affine fit 1/2, deviation 1/2), affine laws."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.controllers.neural import linear_feedback_network
from verifier.compiled.affinity import controller_box, measure
from verifier.model.certificate import Activation, ControllerNetwork, Layer, OutputBounds


def abs_network(slope: float = 0.1, bound: float | None = None) -> ControllerNetwork:
    """``u = |e_p|`` exactly: ``(sigma(e_p) + sigma(-e_p)) / (1 - a)`` for the leaky ReLU of slope a."""
    c = 1.0 / (1.0 - slope)
    return ControllerNetwork(activation=Activation(kind="leaky_relu", negative_slope=slope),
                             layers=[Layer(weight=[[1.0, 0.0], [-1.0, 0.0]]), Layer(weight=[[c, c]])],
                             output_bounds=None if bound is None else OutputBounds(lower=[-bound], upper=[bound]))


def test_abs_has_the_closed_form_chebyshev_fit() -> None:
    # on [-1, 1]^2 the best affine fit of |e_p| in the max norm is the constant 1/2, off by 1/2
    a = measure(abs_network(), np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    assert a.kind == "nonlinear"
    assert a.max_deviation == pytest.approx(0.5, abs=1e-9)
    assert a.range == pytest.approx(1.0)
    assert a.share == pytest.approx(0.5, abs=1e-9)
    assert a.fit == pytest.approx((0.5, 0.0, 0.0), abs=1e-7)
    assert "nonlinear" in a.line() and "50% of its range" in a.line()


def test_abs_on_an_off_centre_box_uses_the_kink() -> None:
    # on e_p in [-1, 3] the chord of |e_p| is 1.5 + e_p / 2, 1.5 above the kink at 0: the Chebyshev fit is
    # the chord lowered by 0.75, off by 0.75.  The 7-point grid (-1, -1/3, 1/3, ...) misses the kink; the
    # first layer's region vertices (its switching line e_p = 0 on the box's edges) do not
    a = measure(abs_network(), np.array([-1.0, -1.0]), np.array([3.0, 1.0]), grid=7)
    assert a.max_deviation == pytest.approx(0.75, abs=1e-9)
    assert a.fit == pytest.approx((0.75, 0.5, 0.0), abs=1e-7)


def test_affine_and_clamped_affine_laws() -> None:
    lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])
    a = measure(linear_feedback_network((1.2, 8.0)), lo, hi)
    assert a.kind == "affine" and a.max_deviation < 1e-12
    assert a.fit == pytest.approx((0.0, 1.2, 8.0), abs=1e-9)
    clamped = measure(linear_feedback_network((1.2, 8.0), bound=5.0), lo, hi)  # |u| up to 18.4 on the box
    assert clamped.kind == "affine, clamped" and clamped.raw_deviation < 1e-12
    assert clamped.max_deviation > 1.0 and clamped.range == pytest.approx(10.0)
    inactive = measure(linear_feedback_network((1.2, 8.0), bound=5.0), lo / 10, hi / 10)  # |u| <= 1.84
    assert inactive.kind == "affine"


def test_a_platoon_region_becomes_the_hull_of_the_vehicles_boxes() -> None:
    lo, hi = controller_box(np.array([-2.0, -5.0, -1.0, -1.0]), np.array([2.0, 5.0, 1.0, 3.0]))
    assert lo.tolist() == [-2.0, -5.0] and hi.tolist() == [2.0, 5.0]


def test_wrong_shape_is_refused() -> None:
    net = ControllerNetwork(layers=[Layer(weight=[[1.0, 0.0, 0.0]])])
    with pytest.raises(ValueError, match="2 inputs and 1 output"):
        measure(net, np.zeros(3) - 1, np.ones(3))
