"""The learner's fast paths compute what the direct implementations compute."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.utils import polyak_update

from conftest import PAPER_RULE
from sb3_cacc import MATD3
from sb3_cacc.common.torch_layers import AttentionExtractor
from sb3_cacc.envs import make_vec_env
from sb3_cacc.matd3 import MADDPG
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


def test_foreach_polyak_is_sb3_polyak_update():
    env = make_vec_env(seed=0, **ENV)
    model = MATD3("AttentionPolicy", env, seed=0, device="cpu", **PAPER_RULE)
    for p in model.critic.parameters():
        p.data.add_(1.0)
    sb3 = copy.deepcopy(model.critic_target)
    polyak_update(model.critic.parameters(), sb3.parameters(), 0.005)
    from sb3_cacc.common.optim import polyak_update_

    targets, online = list(model.critic_target.parameters()), list(model.critic.parameters())
    polyak_update_(targets, online, 0.005)
    assert all(th.equal(a, b) for a, b in zip(targets, sb3.parameters()))


def test_target_groups_split_at_target_updates():
    model = MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), seed=0, device="cpu", **PAPER_RULE)
    assert model._target_groups(5) == [2, 2, 1]
    model._n_updates = 1
    assert model._target_groups(5) == [1, 2, 2]
    model.policy_delay = 3
    assert model._target_groups(7) == [2, 3, 2]
    maddpg = MADDPG(env=make_vec_env(seed=0, **ENV), seed=0, device="cpu", **PAPER_RULE)
    assert maddpg._target_groups(3) == [1, 1, 1]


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


def _stepped_pairs(make_optimizer, steps: int = 5):
    """Two copies of the same parameters and optimizer, stepped with ``optimizer.step()`` and
    with :func:`adam_step` on the same gradients; returns both parameter lists and optimizers."""
    from sb3_cacc.common.optim import adam_step

    th.manual_seed(0)
    base = [th.randn(5, 4, requires_grad=True), th.randn(4, requires_grad=True), th.randn(3, requires_grad=True)]
    pairs = []
    for use_helper in (False, True):
        params = [p.detach().clone().requires_grad_(True) for p in base]
        opt = make_optimizer(params)
        th.manual_seed(1)
        for k in range(steps):
            for i, p in enumerate(params):
                p.grad = None if (k == 1 and i == 2) else th.randn_like(p)  # a parameter without gradient once
            adam_step(opt) if use_helper else opt.step()
        pairs.append((params, opt))
    return pairs


@pytest.mark.parametrize("make_optimizer", [
    lambda ps: th.optim.Adam(ps, lr=1e-3, fused=True),
    lambda ps: th.optim.Adam(ps, lr=3e-3, betas=(0.8, 0.9), weight_decay=0.1, eps=1e-6, fused=True),
    lambda ps: th.optim.AdamW(ps, lr=1e-3, weight_decay=0.05, fused=True),
    lambda ps: th.optim.Adam(ps, lr=1e-3),                        # not fused: optimizer.step()
    lambda ps: th.optim.Adam(ps, lr=1e-3, amsgrad=True, fused=True),  # amsgrad: optimizer.step()
    lambda ps: th.optim.RMSprop(ps, lr=1e-3),                     # another optimizer: optimizer.step()
], ids=["adam", "adam-options", "adamw", "adam-unfused", "amsgrad", "rmsprop"])
def test_adam_step_is_optimizer_step_bit_for_bit(make_optimizer):
    (ref, ref_opt), (new, new_opt) = _stepped_pairs(make_optimizer)
    for a, b in zip(ref, new):
        assert th.equal(a, b)
    for a, b in zip(ref, new):
        for key, value in ref_opt.state[a].items():
            assert th.equal(th.as_tensor(value), th.as_tensor(new_opt.state[b][key])), key


def test_adam_step_shared_step_counts_survive_state_dict_round_trips():
    """adam_step counts steps in one shared tensor; state_dict() still has one count per
    parameter, and an optimizer loaded from it (new count tensors) continues bit for bit."""
    from sb3_cacc.common.optim import adam_step

    th.manual_seed(0)
    base = [th.randn(4, 3), th.randn(3)]
    ref = [p.clone().requires_grad_(True) for p in base]
    new = [p.clone().requires_grad_(True) for p in base]
    ref_opt, new_opt = (th.optim.Adam(ps, lr=1e-2, fused=True) for ps in (ref, new))
    grads = [[th.randn_like(p) for p in base] for _ in range(6)]
    for k, g in enumerate(grads):
        if k == 3:  # a save and load in the middle: the state gets new step tensors
            state = copy.deepcopy(new_opt.state_dict())
            new_opt = th.optim.Adam(new, lr=1e-2, fused=True)
            new_opt.load_state_dict(state)
            assert [s["step"].item() for s in state["state"].values()] == [3.0, 3.0]
        for params in (ref, new):
            for p, gi in zip(params, g):
                p.grad = gi.clone()
        ref_opt.step()
        adam_step(new_opt)
    assert all(th.equal(a, b) for a, b in zip(ref, new))
    assert [new_opt.state[p]["step"].item() for p in new] == [6.0, 6.0]


def test_adam_step_respects_step_hooks():
    from sb3_cacc.common.optim import adam_step

    param = th.zeros(3, requires_grad=True)
    opt = th.optim.Adam([param], lr=1e-2, fused=True)
    calls = []
    opt.register_step_post_hook(lambda *_: calls.append(1))
    for _ in range(2):
        param.grad = th.ones(3)
        adam_step(opt)
    assert calls == [1, 1]


def test_adam_step_takes_the_direct_path_after_the_first_step(monkeypatch):
    from sb3_cacc.common.optim import adam_step

    param = th.zeros(3, requires_grad=True)
    opt = th.optim.Adam([param], lr=1e-2, fused=True)
    calls = []
    original = opt.step
    monkeypatch.setattr(opt, "step", lambda *a, **k: (calls.append(1), original(*a, **k))[1])
    for _ in range(3):
        param.grad = th.ones(3)
        adam_step(opt)
    assert calls == [1]  # the first step creates the state; the next two are the fused kernel directly
    assert opt.state[param]["step"].item() == 3


def test_compiled_updates_match_the_eager_update(tmp_path):
    """compile_updates=True: the same update (TD targets, critic and actor losses, through
    torch.compile) up to float rounding, with the recipe's executed-command critic; saved and
    loaded without its compiled functions."""
    kwargs = dict(learning_starts=30, batch_size=8, seed=0, device="cpu", target_policy_noise=0.0,
                  critic_action="executed", n_steps=3, reward_scale=0.5, actor_reg=0.1,
                  policy_kwargs=dict(net_arch=dict(pi=[16], qf=[16, 16])))
    models = []
    for c in (False, True):  # one after the other: the constructor seeds numpy's and torch's global generators
        model = MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), compile_updates=c, **kwargs)
        model.learn(30)  # fills the buffer (no update before learning_starts)
        np.random.seed(0)  # the buffer's platoon draws
        model.train(gradient_steps=5, batch_size=8)
        models.append(model)
    eager, compiled = models
    assert "_compiled_updates" not in eager.__dict__ and set(compiled._compiled_updates) == {
        "td_targets", "critic_loss", "actor_loss"}
    for a, b in zip(eager.policy.parameters(), compiled.policy.parameters()):
        assert th.allclose(a, b, atol=1e-5), "the compiled update moved the parameters differently"
    # A hyperparameter the compiled TD targets read changes between train calls: the calls that
    # skip Dynamo's guards (GuardSkippingUpdate) must not run the graph compiled for the old value.
    for model in models:
        model.gamma = 0.5
        np.random.seed(1)
        model.train(gradient_steps=2, batch_size=8)
    for a, b in zip(eager.policy.parameters(), compiled.policy.parameters()):
        assert th.allclose(a, b, atol=1e-5), "the compiled update did not follow the new gamma"
    assert not any(p.requires_grad is False for p in compiled.critic.parameters())  # unfrozen after the actor loss
    compiled.save(tmp_path / "compiled.zip")
    loaded = MATD3.load(tmp_path / "compiled.zip", env=make_vec_env(seed=0, **ENV), device="cpu")
    assert loaded.compile_updates and "_compiled_updates" not in loaded.__dict__


def test_guard_skipping_update_follows_its_key_shapes_and_recompiles():
    """GuardSkippingUpdate inside skipping_guards: calls like an earlier one skip Dynamo's guards
    (a change the key does not cover is then not seen: that is what is skipped); a new key or a
    new shape runs with all guards; a call that Dynamo refuses with the guards skipped runs again
    with them."""
    from sb3_cacc.common.compiling import GuardSkippingUpdate, Same, skipping_guards

    first, second = th.zeros(2), th.zeros(2)  # equal values, two objects: keys compare them by identity
    assert Same(first) == Same(first) and Same(first) != Same(second) and len({Same(first), Same(second)}) == 2

    class Holder:
        scale = 2.0

    holder = Holder()

    def scaled(x):
        return x * holder.scale

    keyed = GuardSkippingUpdate(scaled, key=lambda: holder.scale)
    blind = GuardSkippingUpdate(scaled, key=lambda: None)
    x3, x4 = th.ones(3), th.ones(4)
    with skipping_guards():
        assert keyed(x3).tolist() == [2.0] * 3 and keyed(x3).tolist() == [2.0] * 3
        assert keyed(x4).tolist() == [2.0] * 4  # a new shape: all guards, a new graph
        holder.scale = 3.0
        assert keyed(x3).tolist() == [3.0] * 3  # the key changed: all guards, the new constant
        assert blind(x3).tolist() == [3.0] * 3
        holder.scale = 5.0
        assert blind(x3).tolist() == [3.0] * 3  # outside its key and guards skipped: the old graph
    assert blind(x3).tolist() == [5.0] * 3  # outside the block every call runs its guards

    # Dynamo refuses to compile with the guards skipped when the ones it ran fit no entry: the call
    # runs again with all guards.
    attempts = []

    def refuses_once(*args):
        attempts.append(args)
        if len(attempts) == 2:
            raise RuntimeError("Recompilation triggered with skip_guard_eval_unsafe stance. ...")
        return "ran"

    keyed.fn = refuses_once
    with skipping_guards():
        assert keyed(x3) == "ran" and len(attempts) == 1  # a new signature (scale 5)
        assert keyed(x3) == "ran" and len(attempts) == 3  # seen: refused with the guards skipped, run again
        keyed.fn = lambda *args: (_ for _ in ()).throw(RuntimeError("another error"))
        with pytest.raises(RuntimeError, match="another error"):
            keyed(x3)


def test_skipping_guards_is_one_thread_at_a_time():
    """torch's compile stance is process-wide: while one thread is inside skipping_guards(), a
    GuardSkippingUpdate call from another thread waits for the block to end (else it could run a
    new signature with the guards skipped)."""
    import threading
    import time

    from sb3_cacc.common.compiling import GuardSkippingUpdate, skipping_guards

    update = GuardSkippingUpdate(lambda x: x + 1, key=lambda: None)
    update.fn = lambda x: x + 1  # not compiled: the test is about the lock around the stance
    inside, release, order = threading.Event(), threading.Event(), []

    def trainer():
        with skipping_guards():
            inside.set()
            release.wait(10)
            order.append("block ended")

    def other():
        inside.wait(10)
        order.append(("called", update(1)))

    threads = [threading.Thread(target=trainer), threading.Thread(target=other)]
    for t in threads:
        t.start()
    inside.wait(10)
    time.sleep(0.3)
    assert order == []  # the other thread's call waits for the block
    release.set()
    for t in threads:
        t.join(10)
    assert order == ["block ended", ("called", 2)]


def test_compile_updates_without_a_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(ValueError, match="needs a C\\+\\+ compiler"):
        MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), compile_updates=True, device="cpu")


def test_relu_backward_pass_reads_the_output_instead_of_a_mask():
    """ReLUBackwardFromOutput turns where(relu(x) <= 0, 0, g) into g * sign(relu(x)): no
    comparison (no bool mask for inductor to save), the same values, zeros of x included."""
    from torch._subclasses.fake_tensor import FakeTensorMode

    from sb3_cacc.common.compiling import ReLUBackwardFromOutput

    aten = th.ops.aten
    graph = th.fx.Graph()
    x, g = graph.placeholder("x"), graph.placeholder("g")
    y = graph.call_function(aten.relu.default, (x,))
    alias = graph.call_function(aten.alias.default, (y,))
    mask = graph.call_function(aten.le.Scalar, (alias, 0))
    zero = graph.call_function(aten.scalar_tensor.default, (0,))
    not_relu = graph.call_function(aten.le.Scalar, (x, 0))  # x is not a ReLU output: left as it is
    other = graph.call_function(aten.where.self, (not_relu, zero, g))
    graph.output((graph.call_function(aten.where.self, (mask, zero, g)), other))
    with FakeTensorMode() as mode:
        fake = {"x": mode.from_tensor(th.zeros(4)), "g": mode.from_tensor(th.zeros(4))}
        for node in graph.nodes:
            if node.op == "placeholder":
                node.meta["val"] = fake[node.name]
            elif node.op == "call_function":
                node.meta["val"] = node.target(*(a.meta["val"] if isinstance(a, th.fx.Node) else a for a in node.args))
    ReLUBackwardFromOutput()(graph)
    targets = [n.target for n in graph.nodes if n.op == "call_function"]
    assert targets.count(aten.where.self) == 1 and targets.count(aten.le.Scalar) == 1  # only the non-ReLU one is left
    assert aten.sign.default in targets
    xs, gs = th.tensor([-1.0, 0.0, 2.0, -0.0]), th.tensor([3.0, -4.0, 5.0, 6.0])
    rewritten, untouched = th.fx.GraphModule(th.nn.Module(), graph)(xs, gs)
    assert th.equal(rewritten, th.where(th.relu(xs) <= 0, 0.0, gs)) and th.equal(untouched, th.where(xs <= 0, 0.0, gs))


def test_compile_update_applies_the_relu_pass_and_keeps_the_gradients(monkeypatch):
    """compile_update compiles through the pass (it finds both ReLUs of a small MLP in the joint
    graph torch builds) and the gradients stay eager's."""
    import torch._inductor.config as inductor_config

    from sb3_cacc.common import compiling

    rewrites = []

    class Counting(compiling.ReLUBackwardFromOutput):
        def __call__(self, graph):
            count = lambda: sum(n.target is th.ops.aten.where.self for n in graph.nodes)  # noqa: E731
            before = count()
            super().__call__(graph)
            rewrites.append(before - count())

    monkeypatch.setattr(compiling, "ReLUBackwardFromOutput", Counting)
    monkeypatch.setattr(inductor_config, "force_disable_caches", True)  # compile here, whatever is cached
    th.manual_seed(0)
    net = th.nn.Sequential(th.nn.Linear(5, 16), th.nn.ReLU(), th.nn.Linear(16, 16), th.nn.ReLU(), th.nn.Linear(16, 1))
    x = th.randn(64, 5)

    def loss(inputs: th.Tensor) -> th.Tensor:
        return net(inputs).pow(2).mean()

    eager = th.autograd.grad(loss(x), list(net.parameters()))
    compiled = th.autograd.grad(compiling.compile_update(loss)(x), list(net.parameters()))
    assert sum(rewrites) == 2, f"the pass rewrote {rewrites} ReLU backwards, expected 2"
    for a, b in zip(eager, compiled):
        assert th.allclose(a, b, atol=1e-6)


def test_zero_grad_sets_the_gradients_to_none_and_respects_an_override():
    from sb3_cacc.common.optim import zero_grad

    params = [th.nn.Parameter(th.randn(3)) for _ in range(2)]
    optimizer = th.optim.Adam(params)
    sum(p.sum() for p in params).backward()
    zero_grad(optimizer)
    assert all(p.grad is None for p in params)

    class Zeroing(th.optim.Adam):
        def zero_grad(self, set_to_none: bool = True) -> None:
            super().zero_grad(set_to_none=False)

    custom = Zeroing(params)
    sum(p.sum() for p in params).backward()
    zero_grad(custom)
    assert all(p.grad is not None and not p.grad.any() for p in params)
