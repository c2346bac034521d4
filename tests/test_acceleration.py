"""The acceleration module's fast paths compute what their plain versions compute
(:mod:`sb3_cacc.common.acceleration`), and each falls back to the plain one.

The fused Adam step against ``optimizer.step()``, the foreach Polyak update against SB3's
``polyak_update``, numpy's clip ufunc against ``np.clip``, the one-call exploration noise against
SB3's per-slot draws, grouped sampling, the compiled update against the eager one, and the whole
accelerated ``MATD3.train`` against the plain reference (``MATD3.accelerated = False``).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update

from conftest import PAPER_RULE
from sb3_cacc import MATD3
from sb3_cacc.common import acceleration
from sb3_cacc.envs import make_vec_env
from sb3_cacc.matd3 import MADDPG
from sb3_cacc.matd3.algo import SlotGaussianNoise
from sb3_cacc.matd3.buffers import PlatoonSamples

ENV = dict(n_platoons=2, n_vehicles=3, horizon=20, delay=0.5, ovm_filter=True)


@pytest.mark.parametrize("foreach", [True, False], ids=["foreach", "fallback"])
def test_polyak_update_is_sb3_polyak_update(monkeypatch, foreach):
    """Two foreach calls, SB3's argument order, bit for bit SB3's loop; without the foreach
    kernels, SB3's own."""
    monkeypatch.setattr(acceleration, "FOREACH", foreach and acceleration.FOREACH)
    env = make_vec_env(seed=0, **ENV)
    model = MATD3("AttentionPolicy", env, seed=0, device="cpu", **PAPER_RULE)
    for p in model.critic.parameters():
        p.data.add_(1.0)
    sb3 = copy.deepcopy(model.critic_target)
    polyak_update(model.critic.parameters(), sb3.parameters(), 0.005)
    targets, online = list(model.critic_target.parameters()), list(model.critic.parameters())
    acceleration.polyak_update(online, targets, 0.005)
    assert all(th.equal(a, b) for a, b in zip(targets, sb3.parameters()))
    with pytest.raises(ValueError):  # ours or SB3's zip(strict=True)
        acceleration.polyak_update(online[:-1], targets, 0.005)


def test_target_groups_split_at_target_updates():
    assert acceleration.target_groups(0, 2, 5) == [2, 2, 1]
    assert acceleration.target_groups(1, 2, 5) == [1, 2, 2]
    assert acceleration.target_groups(1, 3, 7) == [2, 3, 2]
    assert acceleration.target_groups(0, 1, 3) == [1, 1, 1]  # MADDPG: a target update after every step
    assert acceleration.target_groups(4, 2, 0) == []


def test_grouped_samples_slice_one_draw_or_concatenate_per_step_draws():
    """one_call: one draw of up to max_rows rows for several groups, sliced in order; otherwise
    each step's batch drawn alone and a group's batches concatenated."""
    draws, kind = [], PlatoonSamples

    def sample(rows):
        draws.append(rows)
        start = sum(draws[:-1])
        return kind(*(th.arange(start, start + rows) for _ in range(5)))

    groups = acceleration.grouped_samples(sample, [2, 2, 1], 4, one_call=True, max_rows=16)
    got = [g.observations.tolist() for g in groups]
    assert draws == [16, 4]  # 2 + 2 groups' steps fit 16 rows; the last group is another draw
    assert got == [list(range(0, 8)), list(range(8, 16)), list(range(16, 20))]
    draws.clear()
    kind = ReplayBufferSamples  # a custom buffer's samples
    got = [(type(g).__name__, g.observations.tolist())
           for g in acceleration.grouped_samples(sample, [2, 1], 3, one_call=False)]
    assert draws == [3, 3, 3]
    assert got == [("ReplayBufferSamples", list(range(0, 6))), ("ReplayBufferSamples", list(range(6, 9)))]


def _stepped_pairs(make_optimizer, steps: int = 5):
    """Two copies of the same parameters and optimizer, stepped with ``optimizer.step()`` and
    with :func:`adam_step` on the same gradients; returns both parameter lists and optimizers."""
    from sb3_cacc.common.acceleration import adam_step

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
    from sb3_cacc.common.acceleration import adam_step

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
    from sb3_cacc.common.acceleration import adam_step

    param = th.zeros(3, requires_grad=True)
    opt = th.optim.Adam([param], lr=1e-2, fused=True)
    calls = []
    opt.register_step_post_hook(lambda *_: calls.append(1))
    for _ in range(2):
        param.grad = th.ones(3)
        adam_step(opt)
    assert calls == [1, 1]


def test_adam_step_without_the_fused_kernels_is_optimizer_step(monkeypatch):
    """FUSED_ADAM false (a torch without the private kernels or hooks): every step is optimizer.step()."""
    monkeypatch.setattr(acceleration, "FUSED_ADAM", False)
    param = th.zeros(3, requires_grad=True)
    opt = th.optim.Adam([param], lr=1e-2, fused=True)
    calls = []
    original = opt.step
    monkeypatch.setattr(opt, "step", lambda *a, **k: (calls.append(1), original(*a, **k))[1])
    for _ in range(3):
        param.grad = th.ones(3)
        acceleration.adam_step(opt)
    assert calls == [1, 1, 1]


def test_adam_step_takes_the_direct_path_after_the_first_step(monkeypatch):
    from sb3_cacc.common.acceleration import adam_step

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
    from sb3_cacc.common.acceleration import GuardSkippingUpdate, Same, skipping_guards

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

    from sb3_cacc.common.acceleration import GuardSkippingUpdate, skipping_guards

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


@pytest.mark.parametrize("compiler", [True, False], ids=["g++", "no-compiler"])
def test_compile_updates_auto_compiles_long_cpu_runs_only(monkeypatch, compiler):
    """compile_updates="auto" (the default): compiled for a learn() run that ends at >= 100k platoon
    steps on a CPU with a C++ compiler; eager for a short run, on CUDA, or without a compiler (no
    error then); True / False as set. learn() decides at its start, by the step the run ends at."""
    monkeypatch.setattr(acceleration, "has_cxx_compiler", lambda: compiler)
    long = acceleration.AUTO_COMPILE_STEPS
    assert acceleration.compiles_updates("auto", long, "cpu") is compiler
    assert not acceleration.compiles_updates("auto", long - 1, "cpu")
    assert not acceleration.compiles_updates("auto", long, "cuda")
    assert acceleration.compiles_updates(True, 10, "cpu") and not acceleration.compiles_updates(False, long, "cpu")
    with pytest.raises(ValueError, match="true, false or auto"):
        acceleration.compiles_updates("yes", long, "cpu")

    model = MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), seed=0, device="cpu")
    assert model.compile_updates == "auto" and not model._compiling()  # before any learn(): eager
    model.learn(40)
    assert not model._compiling() and "_compiled_updates" not in model.__dict__  # a short run stays eager
    model._setup_learn(long - model.num_timesteps, reset_num_timesteps=False)  # a run that ends at 100k
    assert model._compiling() is compiler
    model._setup_learn(10, reset_num_timesteps=False)
    assert not model._compiling()
    with pytest.raises(ValueError, match="True, False or 'auto'"):
        MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), compile_updates="yes", device="cpu")


def test_relu_backward_pass_reads_the_output_instead_of_a_mask():
    """ReLUBackwardFromOutput turns where(relu(x) <= 0, 0, g) into g * sign(relu(x)): no
    comparison (no bool mask for inductor to save), the same values, zeros of x included."""
    from torch._subclasses.fake_tensor import FakeTensorMode

    from sb3_cacc.common.acceleration import ReLUBackwardFromOutput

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

    from sb3_cacc.common import acceleration

    rewrites = []

    class Counting(acceleration.ReLUBackwardFromOutput):
        def __call__(self, graph):
            count = lambda: sum(n.target is th.ops.aten.where.self for n in graph.nodes)  # noqa: E731
            before = count()
            super().__call__(graph)
            rewrites.append(before - count())

    monkeypatch.setattr(acceleration, "ReLUBackwardFromOutput", Counting)
    monkeypatch.setattr(inductor_config, "force_disable_caches", True)  # compile here, whatever is cached
    th.manual_seed(0)
    net = th.nn.Sequential(th.nn.Linear(5, 16), th.nn.ReLU(), th.nn.Linear(16, 16), th.nn.ReLU(), th.nn.Linear(16, 1))
    x = th.randn(64, 5)

    def loss(inputs: th.Tensor) -> th.Tensor:
        return net(inputs).pow(2).mean()

    eager = th.autograd.grad(loss(x), list(net.parameters()))
    compiled = th.autograd.grad(acceleration.compile_update(loss)(x), list(net.parameters()))
    assert sum(rewrites) == 2, f"the pass rewrote {rewrites} ReLU backwards, expected 2"
    for a, b in zip(eager, compiled):
        assert th.allclose(a, b, atol=1e-6)


def test_zero_grad_sets_the_gradients_to_none_and_respects_an_override():
    from sb3_cacc.common.acceleration import zero_grad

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


def test_clip_is_np_clip():
    assert acceleration.CLIP_UFUNC  # numpy 1.x and 2.x both have the ufunc: the fast path is the one tested
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 5)) * 3
    a[0, 0] = np.nan
    lo, hi = np.array(-1.0), rng.uniform(0.5, 2.0, size=5)
    assert np.array_equal(acceleration.clip(a, lo, hi), np.clip(a, lo, hi), equal_nan=True)
    out, ref = a.copy(), a.copy()
    acceleration.clip(out, -2.0, 2.0, out=out)
    np.clip(ref, -2.0, 2.0, out=ref)
    assert np.array_equal(out, ref, equal_nan=True)
    assert acceleration.clip(5.0, 0.0, 1.0) == 1.0


def test_noise_in_one_draw_is_sb3_per_slot_noise_and_falls_back():
    base = NormalActionNoise(np.zeros(3), np.full(3, 0.3))
    sb3, ours = VectorizedActionNoise(base, 6), SlotGaussianNoise(base, 6)
    np.random.seed(0)
    expected = [sb3() for _ in range(3)]
    np.random.seed(0)
    got = [ours() for _ in range(3)]
    assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(expected, got))

    class Bare(NormalActionNoise):  # a noise without the private attributes read: SB3's draws
        def __init__(self):
            super().__init__(np.zeros(3), np.full(3, 0.3))
            del self._mu

        def __call__(self):
            return np.random.normal(0.0, 0.3, size=3).astype(np.float32)

    assert acceleration.normal_noise_draw(Bare(), 2) is None
    assert SlotGaussianNoise(Bare(), 2)().shape == (2, 3)


def test_skipping_guards_without_the_stance_changes_nothing(monkeypatch):
    monkeypatch.setattr(acceleration, "SKIP_GUARDS", False)
    with acceleration.skipping_guards():
        assert not acceleration._skipping()


def _stream(model, rows: int = 1024):
    """Replace the replay buffer's ``sample`` by successive slices of one fixed draw: the plain
    update (one draw per step) and the accelerated one (one per group) then see the same rows."""
    np.random.seed(0)
    data, pos = model.replay_buffer.sample(rows), [0]

    def sample(n, env=None):
        start = pos[0]
        pos[0] += n
        return type(data)(*(None if t is None else t[start:start + n] for t in data))

    model.replay_buffer.sample = sample


@pytest.mark.parametrize("algo, kwargs", [
    (MATD3, {}),  # the damarl defaults: executed-command critic, n-step returns, target smoothing, delay 2
    (MATD3, dict(actor_objective="platoon", policy_delay=3)),
    (MATD3, dict(normalize_targets=True, actor_objective="normalized", policy_delay=1)),
    (MADDPG, dict(policy="MlpPolicy")),
], ids=["matd3", "platoon-objective", "normalized", "maddpg"])
def test_accelerated_train_is_the_plain_reference(algo, kwargs):
    """MATD3.train with accelerated=True (grouped sampling and targets, fused Adam, foreach Polyak)
    and with accelerated=False (SB3's TD3.train step by step) move the parameters alike, given the
    same replay rows and target noise. (B * N * A = 144 smoothing draws a step, a multiple of 16:
    torch's randn then draws a group's noise as the steps' draws one after the other.)"""
    kwargs = dict(kwargs)
    policy = kwargs.pop("policy", "AttentionPolicy")
    models, built = [], None
    for accelerated in (True, False):
        model = algo(policy, make_vec_env(seed=0, **ENV), learning_starts=40, batch_size=16, seed=0, device="cpu",
                     policy_kwargs=dict(net_arch=dict(pi=[16], qf=[32, 32])), **kwargs)
        model.learn(40)  # fills the buffer, no update yet
        built = built or [p.clone() for p in model.policy.parameters()]
        model.accelerated = accelerated
        _stream(model)
        th.manual_seed(1)
        model.train(gradient_steps=7, batch_size=16)
        models.append(model)
    fast, plain = models
    assert fast._n_updates == plain._n_updates == 7
    assert not any(th.equal(a, b) for a, b in zip(built, fast.policy.parameters())), "a parameter did not move"
    for (name, a), b in zip(fast.policy.named_parameters(), plain.policy.parameters()):
        # bit for bit on this project's machines; another BLAS may round the batched targets otherwise
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-7, msg=name)
    for key in ("train/critic_loss", "train/actor_loss"):
        assert np.isclose(fast.logger.name_to_value[key], plain.logger.name_to_value[key], rtol=1e-4), key


def test_the_plain_reference_trains_end_to_end():
    model = MATD3("AttentionPolicy", make_vec_env(seed=0, **ENV), learning_starts=20, batch_size=8, seed=0,
                  device="cpu", compile_updates=False)
    model.accelerated = False
    model.learn(60)
    assert model._n_updates > 0 and "_compiled_updates" not in model.__dict__
