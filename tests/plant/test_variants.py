"""Engine variant specifications (presets, seeded spread, combinations)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfdia.errors import ConfigError
from sfdia.plant.variants import VARIANTS, random_variant, resolve_variant

names = st.sampled_from(sorted(VARIANTS))
parts = st.one_of(names, st.integers(0, 10_000).map(lambda s: f"random:{s}"))


@settings(max_examples=60, deadline=None)
@given(st.lists(parts, min_size=1, max_size=4))
def test_combination_multiplies_factors_and_adds_offsets(spec):
    v = resolve_variant("+".join(spec))
    singles = [resolve_variant(p) for p in spec]
    for k in {k for s in singles for k in s.scale}:
        assert v.scale[k] == pytest.approx(math.prod(s.scale.get(k, 1.0) for s in singles))
    for k in {k for s in singles for k in s.offsets}:
        assert v.offsets[k] == pytest.approx(sum(s.offsets.get(k, 0.0) for s in singles))


def test_random_spread_is_seeded_and_bounded():
    a, b, c = random_variant(7), random_variant(7), random_variant(8)
    assert a.scale == b.scale and a.scale != c.scale
    for f in a.scale.values():
        assert 0.75 < f < 1.25


@pytest.mark.parametrize("bad", ["", "old", "random:x", "aged+", "nominal+zz"])
def test_bad_variant_is_one_clear_error(bad):
    with pytest.raises(ConfigError, match="allowed: nominal, aged"):
        resolve_variant(bad)
