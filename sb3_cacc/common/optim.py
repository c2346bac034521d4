"""Leaner ``optimizer.step()`` (fused Adam/AdamW), ``zero_grad`` and Polyak update: the learner's hot path (issue 12).

At the learner's sizes (a few hundred thousand parameters in a dozen tensors) the fused Adam
kernel itself takes ~150 µs on one CPU core, and ``torch.optim.Adam.step`` spends about as long
again in Python around it (hooks, per-tensor state and device checks, grouping by device and
dtype). :func:`adam_step` calls the same two kernels ``Adam.step`` calls for a fused optimizer
(``_foreach_add_`` on the step counts, then ``_fused_adam_`` or ``_fused_adamw_``) on the
optimizer's own state, so the update is bit for bit the same and the optimizer's
``state_dict`` stays what SB3 saves; any setting outside that narrow case goes through
``optimizer.step()`` unchanged. The step counts are incremented in one call: CPU's
``_foreach_add_`` is a loop of ~10 µs adds, half of ``adam_step``'s ~210 µs for the critics'
twelve tensors; with the counts as views of one tensor it is one add (~100 µs in all).
"""

from __future__ import annotations

import torch as th
from torch.optim.optimizer import _global_optimizer_post_hooks, _global_optimizer_pre_hooks


def adam_step(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.step()``, through the fused kernels directly when that is exactly the same.

    The direct path needs: a plain ``Adam`` or ``AdamW`` with one parameter group, ``fused=True``,
    no ``amsgrad`` / ``maximize`` / ``capturable`` / ``differentiable``, a float learning rate,
    no step hooks or AMP grad scaler, and every parameter with a gradient already stepped once
    (its state exists).
    Otherwise it calls ``optimizer.step()``.
    """
    groups = optimizer.param_groups
    if type(optimizer) not in (th.optim.Adam, th.optim.AdamW) or len(groups) != 1 \
            or getattr(optimizer, "grad_scale", None) is not None or getattr(optimizer, "found_inf", None) is not None \
            or optimizer._optimizer_step_pre_hooks or optimizer._optimizer_step_post_hooks \
            or _global_optimizer_pre_hooks or _global_optimizer_post_hooks:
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


def polyak_update_(targets: list[th.Tensor], online: list[th.Tensor], tau: float) -> None:
    """SB3's ``polyak_update`` (``target = target * (1 - tau)``, then ``+ tau * online``), bit for
    bit, in two ``_foreach`` calls over all tensors. ``1 - tau`` goes in as a 0-d tensor: the same
    float32 product as the Python number, but CPU's ``_foreach_mul_`` would wrap a number into a
    tensor for each of the ~30 tensors (~40% of its time)."""
    with th.no_grad():
        th._foreach_mul_(targets, th.tensor(1 - tau, dtype=targets[0].dtype, device=targets[0].device))
        th._foreach_add_(targets, online, alpha=tau)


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


__all__ = ["adam_step", "polyak_update_", "zero_grad"]
