"""The learner's fast paths compute what the direct implementations compute."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

from conftest import PAPER_RULE
from sb3_cacc import MATD3
from sb3_cacc.common.torch_layers import AttentionExtractor
from sb3_cacc.envs import make_vec_env
from sb3_cacc.matd3.policies import AttentionPolicy
from sb3_cacc.matd3.serialization import safe_load

ENV = dict(n_platoons=2, n_vehicles=3, horizon=20, delay=0.5, ovm_filter=True)


def _obs(env, steps: int = 3) -> th.Tensor:
    obs = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs = env.step(rng.uniform(env.action_space.low, env.action_space.high,
                                   (env.num_envs, *env.action_space.shape)).astype(np.float32))[0]
    return th.as_tensor(obs)


def _reference_attend(ex: AttentionExtractor, observations: th.Tensor):
    """The direct implementation: project keys and values of every token."""
    tokens = observations.reshape(-1, ex.n_tokens, ex.token_dim)
    present = (tokens[..., ex.presence_index] > 0.5) | (th.arange(ex.n_tokens) == 0)
    enc = ex.encoder(tokens)
    b, t, h, d = enc.shape[0], ex.n_tokens, ex.n_heads, ex.head_dim
    q = ex.query(enc[:, 0]).reshape(b, 1, h, d)
    k, v = ex.key_value(enc).reshape(b, t, 2, h, d).unbind(2)
    v = v.masked_fill(~present[:, :, None, None], 0.0)
    scores = (q * k).sum(-1) / math.sqrt(d)
    weights = th.softmax(scores.masked_fill(~present[:, :, None], float("-inf")), dim=1)
    attended = (weights[..., None] * v).sum(1).reshape(b, h * d)
    return enc[:, 0], ex.out(attended), weights.transpose(1, 2)


def test_attention_matches_the_direct_implementation():
    env = make_vec_env(seed=0, **ENV)
    obs = _obs(env)
    ex = AttentionExtractor(env.observation_space)
    for fast, ref in zip(ex._attend(obs), _reference_attend(ex, obs)):
        assert th.allclose(fast, ref, atol=1e-5)
    def reference_features(o):
        ego, attended, _ = _reference_attend(ex, o)
        return ex.decoder(th.cat([ego, attended], dim=-1))

    assert th.allclose(ex(obs), reference_features(obs), atol=1e-5)
    params = list(ex.parameters())
    g_fast = th.autograd.grad(ex(obs).square().sum(), params, allow_unused=True)
    g_ref = th.autograd.grad(reference_features(obs).square().sum(), params)
    for name, fast, ref in zip([n for n, _ in ex.named_parameters()], g_fast, g_ref):
        if fast is None:  # the key bias adds a per-query constant to the scores: no effect after the softmax
            assert name == "key_value.bias" or th.count_nonzero(ref) == 0
            fast = th.zeros_like(ref)
        if name == "key_value.bias":  # its key half has zero gradient either way; the value half is used
            assert th.allclose(ref[: ref.shape[0] // 2], th.zeros(()), atol=1e-5)
        assert th.allclose(fast, ref, atol=1e-4), name


@pytest.mark.parametrize("net_arch", [None, [64], []])
@pytest.mark.parametrize("n_critics", [2, 1])
def test_q1_own_matches_the_direct_implementation(net_arch, n_critics):
    env = make_vec_env(seed=0, **ENV)
    policy_kwargs = {"n_critics": n_critics, **({} if net_arch is None else {"net_arch": net_arch})}
    model = MATD3("AttentionPolicy", env, policy_kwargs=policy_kwargs, seed=0, device="cpu", **PAPER_RULE)
    critic, n = model.critic, env.n_agents
    gen = th.Generator().manual_seed(0)
    obs = th.randn(16, n, env.observation_space.shape[0], generator=gen)
    actions = th.rand(16, n, 3, generator=gen) * 2 - 1
    own = (th.rand(16, n, 3, generator=gen) * 2 - 1).requires_grad_()
    fast, ref = critic.q1_own(obs, actions, own), critic.q1_own_reference(obs, actions, own)
    assert fast.shape == ref.shape == (16, n)
    assert th.allclose(fast, ref, atol=1e-5)
    g_fast, = th.autograd.grad(fast.sum(), own)
    g_ref, = th.autograd.grad(ref.sum(), own)
    assert th.allclose(g_fast, g_ref, atol=1e-5)
    # the actor's gradient through either path, as train() takes it (actor parameters only)
    actor_params = list(model.actor.parameters())
    grads = []
    for f in (critic.q1_own, critic.q1_own_reference):
        model.actor.optimizer.zero_grad()
        (-f(obs, actions, model.actor(obs)).mean()).backward(inputs=actor_params)
        grads.append([p.grad.clone() for p in actor_params])
    for a, b in zip(*grads):
        assert th.allclose(a, b, atol=1e-6)


def test_actor_backward_with_inputs_gives_the_full_backward_gradients():
    env = make_vec_env(seed=0, **ENV)
    model = MATD3("AttentionPolicy", env, seed=0, device="cpu", **PAPER_RULE)
    obs = _obs(env).reshape(env.n_platoons, env.n_agents, -1)
    actions = th.rand(env.n_platoons, env.n_agents, 3) * 2 - 1
    params = list(model.actor.parameters())
    (-model.critic.q1_own(obs, actions, model.actor(obs)).mean()).backward(inputs=params)
    pruned = [p.grad.clone() for p in params]
    model.actor.optimizer.zero_grad()
    (-model.critic.q1_own(obs, actions, model.actor(obs)).mean()).backward()
    assert all(th.equal(a, p.grad) for a, p in zip(pruned, params))


def test_training_counts_updates_and_targets_follow():
    model = MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), learning_starts=20, batch_size=8, seed=0,
                  device="cpu", **PAPER_RULE)
    model.learn(40)
    before = [p.clone() for p in model.critic_target.parameters()]
    n = model._n_updates
    model.train(gradient_steps=5, batch_size=8)
    assert model._n_updates == n + 5
    assert not all(th.equal(a, b) for a, b in zip(before, model.critic_target.parameters()))


def test_adam_is_fused_by_default_and_user_options_win(tmp_path):
    env = make_vec_env(seed=0, **ENV)
    model = MATD3("AttentionPolicy", env, seed=0, device="cpu", **PAPER_RULE)
    assert model.actor.optimizer.defaults["fused"] and model.critic.optimizer.defaults["fused"]
    assert "fused" not in model.policy.optimizer_kwargs  # a default of the build, not a saved setting
    model.save(tmp_path / "m.zip")
    obs = env.reset()
    expected = model.predict(obs, deterministic=True)[0]
    assert np.array_equal(safe_load(tmp_path / "m.zip").predict(obs, deterministic=True)[0], expected)
    resumed = MATD3.load(tmp_path / "m.zip", env=env, device="cpu")
    assert resumed.critic.optimizer.defaults["fused"]
    assert np.array_equal(resumed.predict(obs, deterministic=True)[0], expected)
    resumed.learn(resumed.learning_starts + 20)  # trains after the optimizer state is restored
    own = MATD3("AttentionPolicy", env, policy_kwargs=dict(optimizer_kwargs=dict(foreach=False)), seed=0,
                device="cpu", **PAPER_RULE)
    assert not own.critic.optimizer.defaults["fused"] and own.critic.optimizer.defaults["foreach"] is False
    sgd = AttentionPolicy(env.observation_space, env.action_space, lambda _: 1e-3, n_agents=3,
                          optimizer_class=th.optim.SGD)
    assert isinstance(sgd.critic.optimizer, th.optim.SGD)


@pytest.mark.parametrize("decoder_arch", [[], [32, 16]])
def test_attention_fold_holds_for_other_decoders(decoder_arch):
    """The value/out/decoder fold of ``forward`` for an empty and a two-layer decoder."""
    env = make_vec_env(seed=0, **ENV)
    obs = _obs(env)
    ex = AttentionExtractor(env.observation_space, decoder_arch=decoder_arch)
    ego, attended, _ = _reference_attend(ex, obs)
    assert th.allclose(ex(obs), ex.decoder(th.cat([ego, attended], dim=-1)), atol=1e-5)


def test_rollout_actions_are_the_policy_predictions_and_noise_is_drawn_per_slot():
    env = make_vec_env(seed=0, **ENV)
    model = MATD3("AttentionPolicy", env, learning_starts=0, exploration_noise=0.3, seed=0, device="cpu",
                  **PAPER_RULE)
    model.learn(2 * env.n_platoons)
    from sb3_cacc.matd3.algo import SlotGaussianNoise

    assert isinstance(model.action_noise, SlotGaussianNoise)
    draws = np.stack([model.action_noise() for _ in range(400)])  # (400, slots, A)
    assert draws.shape == (400, env.num_envs, 3)
    assert np.allclose(draws.std(axis=(0, 1)), 0.3, rtol=0.05)
    # without noise, the rollout action is the deterministic prediction
    action, buffer_action = model._sample_action(0, None, env.num_envs)
    predicted, _ = model.predict(model._last_obs, deterministic=True)
    assert np.allclose(action, predicted, atol=1e-5)
    assert np.allclose(buffer_action, model.policy.scale_action(predicted), atol=1e-5)


