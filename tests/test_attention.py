"""AttentionExtractor (docs/spec.md §9): layout from the space, the absent-neighbour mask, weights."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_cacc.common.torch_layers import AttentionExtractor
from sb3_cacc.envs import make_vec_env
from sb3_cacc.matd3.policies import AttentionPolicy


@pytest.fixture(scope="module")
def env():
    return make_vec_env(n_platoons=2, n_vehicles=3, seed=0, ovm_filter=True)


def _obs(env) -> th.Tensor:
    env.reset()
    obs = None
    for _ in range(3):  # a few steps so the tokens are not all at the equilibrium
        obs, *_ = env.step(np.stack([env.action_space.sample() for _ in range(env.num_envs)]))
    return th.as_tensor(obs)


def test_layout_from_space_and_spec_defaults(env):
    ex = AttentionExtractor(env.observation_space)
    space = env.observation_space
    assert (ex.n_tokens, ex.token_dim, ex.presence_index) == (space.n_tokens, space.token_dim, space.presence_index)
    assert [m.out_features for m in ex.encoder if isinstance(m, th.nn.Linear)] == [64, 64]
    assert ex.n_heads == 2 and ex.n_heads * ex.head_dim == 128
    assert ex.features_dim == 128


def test_plain_box_needs_n_tokens(env):
    box = spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32)
    with pytest.raises(ValueError, match="n_tokens"):
        AttentionExtractor(box)
    assert AttentionExtractor(box, n_tokens=3).token_dim == env.observation_space.token_dim
    with pytest.raises(ValueError, match="equal tokens"):
        AttentionExtractor(box, n_tokens=4)


@pytest.mark.parametrize("share", [True, False])
def test_absent_tokens_are_irrelevant(env, share):
    obs = _obs(env)
    space = env.observation_space
    ex = AttentionExtractor(space)
    n, d, flag = space.n_tokens, space.token_dim, space.presence_index
    tokens = obs.reshape(-1, n, d)
    absent = tokens[..., flag] == 0
    assert absent.any(), "first and last vehicles have absent neighbours"
    noisy = tokens.clone()
    noise = th.randn_like(noisy) * 100
    noise[..., flag] = 0  # keep the flag: only the content of absent tokens changes
    noisy[absent] += noise[absent]
    noisy = noisy.reshape(obs.shape)
    assert th.equal(ex(obs), ex(noisy))
    policy = AttentionPolicy(space, env.action_space, lambda _: 1e-3, n_agents=3, share_parameters=share)
    assert th.equal(policy.actor(obs.reshape(2, 3, -1)), policy.actor(noisy.reshape(2, 3, -1)))
    # ...while a present neighbour's content does matter
    present = tokens.clone()
    present[~absent & (th.arange(n) > 0)] += 1.0
    assert not th.equal(ex(obs), ex(present.reshape(obs.shape)))


def test_weights_sum_to_one_over_present_tokens(env):
    obs = _obs(env)
    space = env.observation_space
    ex = AttentionExtractor(space)
    w = ex.attention_weights(obs)  # (B, heads, tokens)
    present = obs.reshape(-1, space.n_tokens, space.token_dim)[..., space.presence_index] > 0.5
    assert w.shape == (obs.shape[0], 2, space.n_tokens)
    assert th.allclose(w.sum(-1), th.ones(obs.shape[0], 2))
    assert th.all(w.masked_select(~present[:, None, :].expand_as(w)) == 0)
    assert th.all(w.masked_select(present[:, None, :].expand_as(w)) > 0)


def test_batched_shapes(env):
    ex = AttentionExtractor(env.observation_space, encoder_arch=[8], attention_dim=8, n_heads=2, decoder_arch=[4])
    x = th.zeros(5, 3, env.observation_space.shape[0])
    assert ex(x).shape == (5, 3, 4)
