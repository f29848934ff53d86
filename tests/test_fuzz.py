"""Property tests over bad input: any value of any agent setting, any action batch, any cloth
point and any seed list is either accepted as it is or refused with a ValueError that names it."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ddpp_bench.agents import REGISTRY, config_type
from ddpp_bench.cloth import Cloth, ClothConfig
from ddpp_bench.config import parse_seeds
from ddpp_bench.tasks.common import validate_discrete_actions

NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))
FAST = settings(max_examples=150, deadline=None)


@FAST
@given(algo=st.sampled_from(list(REGISTRY)), data=st.data())
def test_agent_settings_are_accepted_or_refused_by_name(algo, data):
    cls = config_type(algo)
    numeric = [f for f in dataclasses.fields(cls) if isinstance(getattr(cls(), f.name), (int, float))
               and not isinstance(getattr(cls(), f.name), bool)]
    field = data.draw(st.sampled_from(numeric))
    value = data.draw(NUMBERS)
    try:
        config = cls(**{field.name: value})
    except ValueError as err:
        assert f"{cls.__name__}." in str(err) and "must be" in str(err)
        return
    accepted = getattr(config, field.name)
    assert not isinstance(accepted, float) or math.isfinite(accepted)


ACTION_ARRAYS = st.one_of(
    st.integers(-5, 40),
    st.lists(st.integers(-5, 40), min_size=0, max_size=4).map(np.array),
    st.lists(st.floats(-5, 40), min_size=1, max_size=4).map(np.array),
    st.lists(st.integers(-5, 40), min_size=0, max_size=4).map(torch.tensor),
    st.lists(st.booleans(), min_size=1, max_size=4).map(torch.tensor),
    st.text(max_size=3),
)


@FAST
@given(actions=ACTION_ARRAYS, num_envs=st.integers(1, 3))
def test_actions_are_accepted_exactly_or_refused(actions, num_envs):
    try:
        out = validate_discrete_actions(actions, 30, num_envs, "cpu")
    except ValueError as err:
        assert str(err).startswith(("bad action", "action out of range"))
        return
    assert out.dtype == torch.int64 and out.shape == (num_envs,) and bool(((out >= 0) & (out < 30)).all())
    assert out.tolist() == torch.as_tensor(actions).reshape(-1).tolist()


@settings(max_examples=25, deadline=None)
@given(point=st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True)))
def test_cloth_points_are_used_or_refused(point):
    cloth = Cloth(ClothConfig(resolution=3, settle_substeps=4, lift_substeps=2, move_substeps=2, lower_substeps=2),
                  num_envs=1)
    xmin, ymin, xmax, ymax = cloth.cfg.table_xy
    x, y = torch.tensor(point, dtype=torch.float32).tolist()  # as the cloth reads it
    on_table = xmin <= x <= xmax and ymin <= y <= ymax
    try:
        cloth.pick_and_place(torch.tensor([point]), torch.tensor([[0.0, 0.0]]))
    except ValueError as err:
        assert not on_table and "pick_xy must be finite points over the table" in str(err)
        return
    assert on_table and torch.isfinite(cloth.pos).all()


@FAST
@given(text=st.text(alphabet="0123456789-, x", max_size=8))
def test_seed_lists_parse_or_are_refused_by_name(text):
    try:
        seeds = parse_seeds(text)
    except ValueError as err:
        assert str(err).startswith(f"bad --seeds '{text}'")
        return
    assert seeds and all(isinstance(s, int) for s in seeds)
