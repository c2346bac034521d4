"""The learner's speed paths, and the one module that touches private torch / numpy / SB3 API (issue 28).

Ground floor: imports nothing else of ``sb3_cacc``. Nothing else in the package uses an
underscored name of torch, numpy or SB3 (``tests/test_layout.py`` checks): what needs one comes
here, behind a check that the private name exists, with the plain public call beside it as the
fallback. Each fast path is tested equal to its plain version (``tests/test_acceleration.py``).
:meth:`sb3_cacc.matd3.MATD3.train` reads like SB3's ``TD3.train`` and calls these through its one
switch, :attr:`~sb3_cacc.matd3.MATD3.accelerated` (on by default; docs/learner.md, throughput).

============================  ==========================================  =====================================
fast path                     private API (checked by)                    plain version / fallback
============================  ==========================================  =====================================
:func:`adam_step`             ``th._fused_adam_`` / ``_fused_adamw_``,    ``optimizer.step()``
                              ``th._foreach_add_``, the optimizer's step
                              hooks (``FUSED_ADAM``)
:func:`zero_grad`             none (skips the profiler context)           ``optimizer.zero_grad()``
:func:`polyak_update`         ``th._foreach_mul_`` / ``_foreach_add_``    SB3's ``polyak_update``
                              (``FOREACH``)
:func:`clip`                  numpy's ``clip`` ufunc from                 ``np.clip``
                              ``numpy._core.umath`` (``CLIP_UFUNC``)
:func:`normal_noise_draw`     SB3 ``NormalActionNoise``'s ``_mu``,        SB3's ``VectorizedActionNoise``
                              ``_sigma``, ``_dtype``                      (one draw per slot)
:func:`compile_update`        ``torch._inductor``'s ``CustomGraphPass``   ``th.compile`` without the pass
                              (on the first compile), aten op names
:func:`skipping_guards`       ``set_stance``'s ``skip_guard_eval_unsafe`` all guards run
                              (``SKIP_GUARDS``); Dynamo's refusal told
                              by its error text
:func:`target_groups`,        none (grouped sampling)                     one ``sample`` per gradient step
:func:`grouped_samples`
============================  ==========================================  =====================================

**Adam** (issue 12). At the learner's sizes (a few hundred thousand parameters in a dozen
tensors) the fused Adam kernel takes ~150 µs on one CPU core, and ``torch.optim.Adam.step``
spends about as long again in Python around it (hooks, per-tensor state and device checks,
grouping by device and dtype). :func:`adam_step` calls the two kernels ``Adam.step`` calls for a
fused optimizer (``_foreach_add_`` on the step counts, then ``_fused_adam_`` or
``_fused_adamw_``) on the optimizer's own state, so the update is bit for bit the same and the
``state_dict`` stays what SB3 saves. The step counts are incremented in one call: CPU's
``_foreach_add_`` is a loop of ~10 µs adds, half of ``adam_step``'s ~210 µs for the critics'
twelve tensors; with the counts as views of one tensor it is one add (~100 µs in all).

**torch.compile** (``MATD3(compile_updates=True)``). :func:`compile_update` is
``torch.compile(fn, dynamic=False)`` plus one joint-graph pass, :class:`ReLUBackwardFromOutput`.
Without it, inductor's CPU code is *slower* than eager for these networks: ReLU's backward is
``where(y <= 0, 0, grad)`` on the ReLU output ``y``, and the partitioner saves the mask ``y <= 0``
from the forward as a bool tensor, written by a vectorized mask-to-bool store that ran ~15x slower
than eager's whole comparison on this project's AVX2 machines (torch 2.13: 805 µs against 46 µs
for 49,152 numbers). The actor's three 768x64 encoder and decoder masks took 2.3 ms of the 4.1 ms
compiled actor-loss forward. The pass makes the backward read ``y`` itself, which the next
layer's weight gradient keeps anyway: ``grad * sign(y)`` (``y >= 0``, so ``sign(y)`` is 1 where
``y > 0`` and 0 where ``y == 0``, the same as the ``where`` for every finite gradient). Same-process
A/B, batch 32 platoon rows: 1.168x the platoon steps/s of the compiled update without the pass
(docs/notebook/learner-history.md). The pass has a :meth:`~ReLUBackwardFromOutput.uuid`, so
inductor's caches key on it. :class:`GuardSkippingUpdate` wraps a compiled update so that, inside
:func:`skipping_guards`, a call like one already run skips Dynamo's guard evaluation (~170 µs a
call; 1.155x the platoon steps/s at batch 32 platoon rows).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import shutil
import threading
import types
from collections.abc import Hashable, Iterator
from typing import Any, Callable

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update as sb3_polyak_update

# -- version checks: each private name is looked up once; a missing one selects the public call --------------
try:  # torch's process-wide optimizer hooks (Adam.step runs them; adam_step must see them)
    from torch.optim.optimizer import _global_optimizer_post_hooks, _global_optimizer_pre_hooks
except ImportError:  # not in this torch: adam_step cannot tell whether hooks are set, so it calls step()
    _global_optimizer_pre_hooks = _global_optimizer_post_hooks = None  # type: ignore[assignment]

FUSED_ADAM: bool = all(hasattr(th, name) for name in ("_fused_adam_", "_fused_adamw_", "_foreach_add_")) \
    and _global_optimizer_pre_hooks is not None and _global_optimizer_post_hooks is not None
"""Whether :func:`adam_step` can call the fused kernels itself (else it is ``optimizer.step()``)."""
FOREACH: bool = hasattr(th, "_foreach_mul_") and hasattr(th, "_foreach_add_")
"""Whether :func:`polyak_update` runs as two ``_foreach`` calls (else SB3's ``polyak_update``)."""

try:  # numpy 2: np.clip's ufunc (np.clip's Python wrapper costs more than the clip itself on a few thousand numbers)
    from numpy._core.umath import clip as _clip_ufunc  # type: ignore[attr-defined]  # not in numpy's stubs
except ImportError:
    try:  # numpy 1.x
        from numpy.core.umath import clip as _clip_ufunc  # type: ignore[no-redef]
    except ImportError:
        _clip_ufunc = None
CLIP_UFUNC: bool = _clip_ufunc is not None
"""Whether :func:`clip` is numpy's ``clip`` ufunc (else ``np.clip``)."""

SKIP_GUARDS: bool = hasattr(th, "compiler") and hasattr(th.compiler, "set_stance") \
    and "skip_guard_eval_unsafe" in inspect.signature(th.compiler.set_stance).parameters
"""Whether :func:`skipping_guards` skips Dynamo's guards (else every compiled call runs them)."""


# -- the optimizer step -------------------------------------------------------------------------------------
def _has_step_hooks(optimizer: th.optim.Optimizer) -> bool:
    """Whether a step hook is registered on ``optimizer`` or globally (True when it cannot tell)."""
    pre = getattr(optimizer, "_optimizer_step_pre_hooks", None)
    post = getattr(optimizer, "_optimizer_step_post_hooks", None)
    return pre is None or post is None or bool(pre or post or _global_optimizer_pre_hooks
                                               or _global_optimizer_post_hooks)


def adam_step(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.step()``, through the fused kernels directly when that is exactly the same.

    The direct path needs: :data:`FUSED_ADAM`, a plain ``Adam`` or ``AdamW`` with one parameter
    group, ``fused=True``, no ``amsgrad`` / ``maximize`` / ``capturable`` / ``differentiable``, a
    float learning rate, no step hooks or AMP grad scaler, and every parameter with a gradient
    already stepped once (its state exists). Otherwise it calls ``optimizer.step()``.
    """
    groups = optimizer.param_groups
    if not FUSED_ADAM or type(optimizer) not in (th.optim.Adam, th.optim.AdamW) or len(groups) != 1 \
            or getattr(optimizer, "grad_scale", None) is not None or getattr(optimizer, "found_inf", None) is not None \
            or _has_step_hooks(optimizer):
        optimizer.step()
        return
    group = groups[0]
    if not group.get("fused") or group.get("amsgrad") or group.get("maximize") or group.get("capturable") \
            or group.get("differentiable") or isinstance(group["lr"], th.Tensor):
        optimizer.step()
        return
    kernel = th._fused_adamw_ if group.get("decoupled_weight_decay") else th._fused_adam_
    params = [p for p in group["params"] if p.grad is not None]
    states = [optimizer.state.get(p) for p in params]
    if not params or any(not s for s in states):  # the first step creates the state
        optimizer.step()
        return
    steps = [s["step"] for s in states]  # type: ignore[index]
    beta1, beta2 = group["betas"]
    with th.no_grad():
        shared = _shared_step_counts(optimizer, states, steps) if len(params) == len(group["params"]) else None
        if shared is None:
            th._foreach_add_(steps, 1)
        else:  # one add for every step count (CPU's _foreach_add_ is a loop of ~10 µs adds)
            counts, steps = shared
            counts.add_(1)
        kernel(params, [p.grad for p in params], [s["exp_avg"] for s in states],  # type: ignore[index]
               [s["exp_avg_sq"] for s in states], [], steps, lr=group["lr"], beta1=beta1, beta2=beta2,  # type: ignore[index]
               weight_decay=group["weight_decay"], eps=group["eps"], amsgrad=False, maximize=False)


def _shared_step_counts(optimizer: th.optim.Optimizer, states: list,
                        steps: list) -> tuple[th.Tensor, list[th.Tensor]] | None:
    """``(counts, views)``: one 1-D tensor whose elements are the ``steps`` (the ``states``'
    ``state["step"]`` counts), and those elements as the 0-d views the states now hold.

    Made on first use from the counts' values and cached on the optimizer; made again when the
    state holds other tensors (``load_state_dict`` puts new ones in). The optimizer's state keeps
    one 0-d ``step`` tensor per parameter with the same values, so ``state_dict`` is unchanged.
    ``None`` when the counts are not all 0-d tensors of one dtype and device.
    """
    cached = optimizer.__dict__.get("_shared_step_counts")
    if cached is not None and len(cached[1]) == len(steps) and all(a is b for a, b in zip(cached[1], steps)):
        return cached
    if any(not isinstance(t, th.Tensor) or t.dim() != 0 or t.dtype != steps[0].dtype or t.device != steps[0].device
           for t in steps):
        return None
    counts = th.stack(steps)
    views = list(counts.unbind(0))
    for state, view in zip(states, views):
        state["step"] = view
    optimizer.__dict__["_shared_step_counts"] = (counts, views)
    return counts, views


def zero_grad(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.zero_grad()`` (``set_to_none=True``, torch's default) without its profiler
    context and lookups: ~5 µs instead of ~45 µs for a dozen tensors. An optimizer class that
    overrides ``zero_grad`` gets its own."""
    if type(optimizer).zero_grad is not th.optim.Optimizer.zero_grad:
        optimizer.zero_grad()
        return
    for group in optimizer.param_groups:
        for p in group["params"]:
            p.grad = None


def polyak_update(params: list[th.Tensor], target_params: list[th.Tensor], tau: float) -> None:
    """SB3's ``polyak_update(params, target_params, tau)`` (``target = target * (1 - tau)``, then
    ``+ tau * param``), bit for bit, in two ``_foreach`` calls over all tensors (:data:`FOREACH`;
    else SB3's own). ``1 - tau`` goes in as a 0-d tensor: the same float32 product as the Python
    number, but CPU's ``_foreach_mul_`` would wrap a number into a tensor for each of the ~30
    tensors (~40% of its time)."""
    if not FOREACH:
        sb3_polyak_update(params, target_params, tau)
        return
    if len(params) != len(target_params):
        raise ValueError("the target networks do not match the online networks")
    with th.no_grad():
        th._foreach_mul_(target_params, th.tensor(1 - tau, dtype=target_params[0].dtype,
                                                  device=target_params[0].device))
        th._foreach_add_(target_params, params, alpha=tau)


# -- numpy and SB3 ------------------------------------------------------------------------------------------
clip: Callable[..., Any] = np.clip if _clip_ufunc is None else _clip_ufunc
"""``np.clip(a, a_min, a_max, out=...)``: numpy's ``clip`` ufunc itself when :data:`CLIP_UFUNC`
(the same values without ``np.clip``'s Python wrapper; the env's hot path calls it a dozen times
a step), else ``np.clip``."""


def normal_noise_draw(noise: Any, n_envs: int) -> np.ndarray | None:
    """``n_envs`` draws of SB3's :class:`~stable_baselines3.common.noise.NormalActionNoise`
    ``noise`` in one ``np.random.normal`` call, ``(n_envs, *shape)``: the numbers SB3's
    ``VectorizedActionNoise`` draws one slot at a time. ``None`` when ``noise`` lacks the
    attributes read (``_mu``, ``_sigma``, ``_dtype``): the caller then draws SB3's way."""
    mu, sigma, dtype = (getattr(noise, name, None) for name in ("_mu", "_sigma", "_dtype"))
    if mu is None or sigma is None or dtype is None:
        return None
    return np.random.normal(mu, sigma, size=(n_envs, *np.shape(mu))).astype(dtype)


# -- grouped sampling ---------------------------------------------------------------------------------------
def target_groups(n_updates: int, policy_delay: int, gradient_steps: int) -> list[int]:
    """``gradient_steps`` steps, the first numbered ``n_updates + 1``, split at the target updates:
    the target networks are the same for all steps of a group (they change after a step whose
    number is a multiple of ``policy_delay``), so a group's TD targets can be computed in one call."""
    groups, n, left = [], n_updates, gradient_steps
    while left > 0:
        size = min(left, policy_delay - n % policy_delay)
        groups.append(size)
        n, left = n + size, left - size
    return groups


def grouped_samples(sample: Callable[[int], Any], groups: list[int], batch_size: int, *, one_call: bool,
                    max_rows: int = 4096) -> Iterator[Any]:
    """One sample of ``size * batch_size`` rows per group of ``groups`` (i.i.d. rows, so the same
    distribution as ``size`` samples of ``batch_size``; ``sample(rows)`` draws from the replay
    buffer). ``one_call``: the buffer's samples are NamedTuples of tensors, sliced here, so several
    groups come from one call of up to ``max_rows`` rows (the buffer does not change during
    ``train``); otherwise each step's batch is drawn alone and a group's are concatenated
    (SB3's ``ReplayBufferSamples``)."""
    if not one_call:
        for size in groups:
            samples = [sample(batch_size) for _ in range(size)]
            # (a field is None where the samples' fields are: mypy cannot see that)
            yield ReplayBufferSamples(*(None if parts[0] is None else th.cat(parts)  # type: ignore[arg-type]
                                        for parts in zip(*samples)))
        return
    i = 0
    while i < len(groups):
        j, rows = i + 1, groups[i] * batch_size
        while j < len(groups) and rows + groups[j] * batch_size <= max(max_rows, batch_size):
            rows, j = rows + groups[j] * batch_size, j + 1
        data, start = sample(rows), 0
        for size in groups[i:j]:
            stop = start + size * batch_size
            yield type(data)(*(None if t is None else t[start:stop] for t in data))
            start = stop
        i = j


# -- torch.compile ------------------------------------------------------------------------------------------
_aten = th.ops.aten
# The aten ops the pass looks through (by name: _unsafe_view is private, so looked up, not assumed).
_VIEWS = tuple(op.default for op in (getattr(_aten, name, None) for name in ("alias", "view", "_unsafe_view",
                                                                             "reshape")) if op is not None)


AUTO_COMPILE_STEPS = 100_000
"""``compile_updates="auto"`` compiles the update for a run of at least this many platoon steps (the
end step of the ``learn`` call): compiling costs ~30-60 s once on one CPU core and saves ~0.6 ms a
platoon step of the default config (eager 386, compiled 506 platoon steps/s on 2026-12-25), so it
pays from ~50-100k platoon steps on."""

COMPILE_SETTINGS = (True, False, "auto")
"""The values of ``compile_updates``."""


def has_cxx_compiler() -> bool:
    """Whether torch.compile's CPU backend finds a C++ compiler (``$CXX``, else g++ / c++ / clang++)."""
    return any(shutil.which(name) for name in (os.environ.get("CXX"), "g++", "c++", "clang++") if name)


def compiles_updates(setting: bool | str, total_timesteps: int, device: th.device | str) -> bool:
    """Whether a ``learn`` run up to ``total_timesteps`` platoon steps compiles its update.

    ``True`` / ``False``: as set. ``"auto"``: on a CPU device with a C++ compiler, for runs of at
    least :data:`AUTO_COMPILE_STEPS` (a short run, a test or a quick start, stays eager: the
    compilation would cost more than it saves; CUDA is not measured here, so it stays eager)."""
    if setting not in COMPILE_SETTINGS:
        raise ValueError(f"compile_updates must be true, false or auto, got {setting!r}")
    if setting != "auto":
        return bool(setting)
    return th.device(device).type == "cpu" and total_timesteps >= AUTO_COMPILE_STEPS and has_cxx_compiler()


def require_cxx_compiler() -> None:
    """A C++ compiler for torch.compile's CPU backend (``$CXX``, else g++ / c++ / clang++), or a clear error."""
    if not has_cxx_compiler():
        raise ValueError("compile_updates=True needs a C++ compiler for torch.compile's inductor backend and none "
                         "was found (set CXX or install g++); or train without it (compile_updates=False or 'auto'; "
                         "in a config: learner.compile_updates=false)")


def _is_relu_output(node: Any) -> bool:
    """Whether ``node`` is ``relu(...)``, through aliases and views (every value is >= 0 or NaN)."""
    while node.op == "call_function" and node.target in _VIEWS:
        node = node.args[0]
    return node.op == "call_function" and node.target is _aten.relu.default


def _is_zero(arg: Any) -> bool:
    if isinstance(arg, (int, float)):
        return arg == 0
    return (getattr(arg, "op", None) == "call_function" and arg.target in (_aten.scalar_tensor.default,
                                                                            _aten.full.default)
            and arg.args[-1] == 0)


class ReLUBackwardFromOutput:
    """Joint-graph pass: ReLU's backward ``where(y <= 0, 0, g)`` becomes ``g * sign(y)``.

    ``y`` must be a ReLU output (through aliases/views) and the threshold 0, so ``sign(y)`` is
    exactly the ReLU derivative (0 at ``y == 0``, as ``threshold_backward``). With no comparison
    left, the partitioner saves no bool mask (see the module docstring for why that matters).
    Only a non-finite gradient differs: ``inf * 0`` is NaN where the ``where`` gave 0.
    """

    VERSION = "sb3_cacc.relu_backward_from_output.v1"

    def __call__(self, graph: th.fx.Graph) -> None:
        for node in list(graph.nodes):
            if node.op != "call_function" or node.target is not _aten.where.self:
                continue
            cond, zero, grad = node.args
            if not (getattr(cond, "op", None) == "call_function" and cond.target is _aten.le.Scalar
                    and cond.args[1] == 0 and _is_zero(zero) and _is_relu_output(cond.args[0])):
                continue
            y = cond.args[0]
            with graph.inserting_before(node):
                sign = graph.call_function(_aten.sign.default, (y,))
                product = graph.call_function(_aten.mul.Tensor, (grad, sign))
            # Later passes and the partitioner read each node's fake value (shape, dtype, strides).
            sign.meta["val"] = _aten.sign.default(y.meta["val"])
            product.meta["val"] = _aten.mul.Tensor(grad.meta["val"], sign.meta["val"])
            node.replace_all_uses_with(product)
            graph.erase_node(node)
        graph.eliminate_dead_code()  # the masks no one reads any more

    def uuid(self) -> str:
        return self.VERSION


@functools.cache
def _inductor_pass_class(cls: type) -> type | None:
    """``cls`` as a subclass of inductor's ``CustomGraphPass`` (whose ``uuid`` its caches key on),
    or ``None`` when this torch has no such class. Imported here, not at the top: importing
    ``torch._inductor`` takes ~1-2 s, which the env's processes (they use :func:`clip`) need not pay."""
    try:
        from torch._inductor.custom_graph_pass import CustomGraphPass
    except ImportError:
        return None
    return types.new_class(cls.__name__, (cls, CustomGraphPass))


def compile_update(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``torch.compile(fn, dynamic=False)`` with :class:`ReLUBackwardFromOutput` (compiles on first
    call); plain ``torch.compile`` when torch has no ``CustomGraphPass``."""
    graph_pass = _inductor_pass_class(ReLUBackwardFromOutput)
    if graph_pass is None:
        return th.compile(fn, dynamic=False)
    return th.compile(fn, dynamic=False, options={"joint_custom_pre_pass": graph_pass()})


_STANCE_LOCK = threading.Lock()  # held by the thread inside skipping_guards()
_THREAD = threading.local()  # .skipping: this thread is inside skipping_guards()


def _skipping() -> bool:
    return getattr(_THREAD, "skipping", False)


@contextlib.contextmanager
def skipping_guards() -> Iterator[None]:
    """Inside the block, :class:`GuardSkippingUpdate` calls like an earlier one skip Dynamo's guards.

    It enters ``torch.compiler.set_stance("default", skip_guard_eval_unsafe=True)`` once (entering
    a stance costs ~15 µs, so not once per call); a call that is new to its
    :class:`GuardSkippingUpdate` switches back to the default stance for itself. Nested blocks are
    one block. torch's stance is process-wide, so one thread at a time is inside a block, and a
    :class:`GuardSkippingUpdate` call from another thread waits for the block to end (two
    compiled models training in threads of one process take turns in their updates). Other
    compiled code run by another thread during a block would skip its guards too. Without
    :data:`SKIP_GUARDS` the block changes nothing.
    """
    if _skipping() or not SKIP_GUARDS:
        yield
        return
    with _STANCE_LOCK, th.compiler.set_stance("default", skip_guard_eval_unsafe=True):
        _THREAD.skipping = True
        try:
            yield
        finally:
            _THREAD.skipping = False


def _signature(arg: Any) -> Hashable:
    """What Dynamo's guards check of one argument: a tensor's shape, strides, dtype, device and
    ``requires_grad``; any other argument (``None`` here) itself, compared by value (so hashable)."""
    if isinstance(arg, th.Tensor):
        return (tuple(arg.shape), arg.stride(), arg.dtype, arg.device, arg.requires_grad)
    return arg


class Same:
    """``obj`` compared by identity, in a key of :class:`GuardSkippingUpdate` (it holds ``obj``,
    so no new object can take its ``id`` while the key is kept; tensors would compare by value)."""

    __slots__ = ("obj",)

    def __init__(self, obj: Any) -> None:
        self.obj = obj

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Same) and other.obj is self.obj

    def __hash__(self) -> int:
        return id(self.obj)


class GuardSkippingUpdate:
    """``fn`` through :func:`compile_update`; inside :func:`skipping_guards`, a call whose
    signature has been seen runs without Dynamo's guard evaluation.

    Dynamo guards every call of a compiled function: the arguments' shapes, strides and dtypes,
    the identity, shape and ``requires_grad`` of every parameter it reads, the Python attributes it
    reads (hyperparameters, flags), the grad mode. For the MATD3 update that is ~170 µs a call on
    CPU, two to three calls a gradient step. A call's *signature* is the grad mode and each
    argument's :func:`_signature`; ``key()`` must return everything else the function reads that
    can change between calls (the caller's parameters and objects as :class:`Same`, their
    ``requires_grad`` and ``training`` flags, the hyperparameters it reads): when it changes, the
    signatures noted are forgotten. A call whose signature is new runs with all guards (it may
    compile) and its signature is noted; inside
    :func:`skipping_guards`, a call whose signature was noted runs with
    ``skip_guard_eval_unsafe`` (PyTorch's documented stance for a warmed-up function): Dynamo
    then evaluates only the guards that tell its cache entries for this code apart (e.g. two
    models in one process). Parameters must change in place (optimizers, ``load_state_dict``,
    SB3's ``set_parameters`` do).
    """

    def __init__(self, fn: Callable[..., Any], key: Callable[[], Hashable]) -> None:
        self.fn = compile_update(fn)
        self.key = key
        self._key: Hashable = None
        self._seen: set[Hashable] = set()

    def __call__(self, *args: Any) -> Any:
        key = self.key()
        if key is not self._key:  # compared once per new key object (the caller makes one per train() call)
            if key != self._key:
                self._seen.clear()
            self._key = key
        signature = (th.is_grad_enabled(), *map(_signature, args))
        if not _skipping():
            with _STANCE_LOCK:  # (not while another thread is inside skipping_guards())
                out = self.fn(*args)
        else:
            if signature in self._seen:
                try:
                    return self.fn(*args)
                except RuntimeError as error:  # the guards it ran found no entry: something outside the key changed
                    # torch names the stance in that error, and has no exception class of its own for it
                    if "skip_guard_eval_unsafe" not in str(error):
                        raise
            with th.compiler.set_stance("default"):  # all guards for a call unlike the ones seen
                out = self.fn(*args)
        self._seen.add(signature)
        return out


__all__ = ["AUTO_COMPILE_STEPS", "CLIP_UFUNC", "COMPILE_SETTINGS", "FOREACH", "FUSED_ADAM", "SKIP_GUARDS",
           "GuardSkippingUpdate", "ReLUBackwardFromOutput", "Same", "adam_step", "clip", "compile_update",
           "compiles_updates", "grouped_samples", "has_cxx_compiler", "normal_noise_draw", "polyak_update",
           "require_cxx_compiler", "skipping_guards", "target_groups", "zero_grad"]
