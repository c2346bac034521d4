"""``torch.compile`` for the learner's update on CPU (``MATD3(compile_updates=True)``, issue 12).

Ground floor: imports nothing else of ``sb3_cacc``.

:func:`compile_update` is ``torch.compile(fn, dynamic=False)`` plus one joint-graph pass,
:class:`ReLUBackwardFromOutput`. Without it, inductor's CPU code is *slower* than eager for
these networks: ReLU's backward is ``where(y <= 0, 0, grad)`` on the ReLU output ``y``, and the
partitioner saves the mask ``y <= 0`` from the forward as a bool tensor, written by a
vectorized mask-to-bool store that ran ~15x slower than eager's whole comparison on this
project's AVX2 machines (torch 2.13: 805 µs against 46 µs for 49,152 numbers, a compiled
``lambda x: x <= 0`` against the eager one). The actor's three 768x64 encoder and decoder
masks took 2.3 ms of the 4.1 ms compiled actor-loss forward. The pass makes the backward read
``y`` itself, which the next layer's weight gradient keeps anyway: ``grad * sign(y)`` (``y >= 0``,
so ``sign(y)`` is 1 where ``y > 0`` and 0 where ``y == 0``, the same as the ``where`` for every
finite gradient). Same-process A/B, batch 32 platoon rows: 1.168x the platoon steps/s of the
compiled update without the pass (docs/notebook/learner-history.md).

The pass has a :meth:`~ReLUBackwardFromOutput.uuid`, so inductor's caches key on it: a graph
compiled without it is never reused for one with it, and the other way round.

:class:`GuardSkippingUpdate` wraps a compiled update so that, inside :func:`skipping_guards`,
a call like one already run with Dynamo's guards skips their evaluation (~170 µs a call; 1.155x
the platoon steps/s at batch 32 platoon rows in a same-process A/B, docs/notebook/learner-history.md).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import threading
from collections.abc import Hashable, Iterator
from typing import Any, Callable

import torch as th
from torch._inductor.custom_graph_pass import CustomGraphPass

_aten = th.ops.aten


def require_cxx_compiler() -> None:
    """A C++ compiler for torch.compile's CPU backend (``$CXX``, else g++ / c++ / clang++), or a clear error."""
    if not any(shutil.which(name) for name in (os.environ.get("CXX"), "g++", "c++", "clang++") if name):
        raise ValueError("compile_updates=True needs a C++ compiler for torch.compile's inductor backend and none "
                         "was found (set CXX or install g++); or train without it (compile_updates=False; in a config: "
                         "learner.compile_updates=false)")


def _is_relu_output(node: Any) -> bool:
    """Whether ``node`` is ``relu(...)``, through aliases and views (every value is >= 0 or NaN)."""
    while node.op == "call_function" and node.target in (_aten.alias.default, _aten.view.default,
                                                          _aten._unsafe_view.default, _aten.reshape.default):
        node = node.args[0]
    return node.op == "call_function" and node.target is _aten.relu.default


def _is_zero(arg: Any) -> bool:
    if isinstance(arg, (int, float)):
        return arg == 0
    return (getattr(arg, "op", None) == "call_function" and arg.target in (_aten.scalar_tensor.default,
                                                                            _aten.full.default)
            and arg.args[-1] == 0)


class ReLUBackwardFromOutput(CustomGraphPass):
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


def compile_update(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``torch.compile(fn, dynamic=False)`` with :class:`ReLUBackwardFromOutput` (compiles on first call)."""
    return th.compile(fn, dynamic=False, options={"joint_custom_pre_pass": ReLUBackwardFromOutput()})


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
    compiled code run by another thread during a block would skip its guards too.
    """
    if _skipping():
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
                    if "skip_guard_eval_unsafe" not in str(error):
                        raise
            with th.compiler.set_stance("default"):  # all guards for a call unlike the ones seen
                out = self.fn(*args)
        self._seen.add(signature)
        return out


__all__ = ["compile_update", "require_cxx_compiler", "ReLUBackwardFromOutput", "GuardSkippingUpdate", "Same",
           "skipping_guards"]
