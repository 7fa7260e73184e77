"""The option groups: routing by field name, replace, defaults written once."""

from __future__ import annotations

import dataclasses

import pytest

from verifier.options import ClaimOptions, SearchOptions, VerifyOptions, field_group


def test_of_routes_fields_to_their_groups():
    o = VerifyOptions.of(mode="worst", bounds="ibp", split="none", workers=2, time_limit_s=5.0)
    assert o.claim.mode == "worst" and o.encoding.bounds == "ibp"
    assert o.search.split == "none" and o.search.time_limit_s == 5.0 and o.execution.workers == 2
    assert o.claim.tolerance == ClaimOptions().tolerance  # untouched fields keep their defaults


def test_replace_returns_a_changed_copy():
    o = VerifyOptions.of(mode="worst")
    p = o.replace(cutoff=False, mode="prove")
    assert o.claim.mode == "worst" and o.search.cutoff is True
    assert p.claim.mode == "prove" and p.search.cutoff is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.claim.mode = "worst"  # type: ignore[misc]


def test_unknown_field_is_a_type_error():
    with pytest.raises(TypeError, match="no field 'use_cutoff'"):
        VerifyOptions.of(use_cutoff=False)


def test_each_field_has_one_group():
    names = [f.name for cls in (ClaimOptions, SearchOptions) for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names))
    assert field_group("split_after_s") == "search" and field_group("reductions") == "encoding"
