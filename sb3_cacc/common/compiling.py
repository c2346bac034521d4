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
compiled update without the pass (docs/learner.md).

The pass has a :meth:`~ReLUBackwardFromOutput.uuid`, so inductor's caches key on it: a graph
compiled without it is never reused for one with it, and the other way round.
"""

from __future__ import annotations

import os
import shutil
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


__all__ = ["compile_update", "require_cxx_compiler", "ReLUBackwardFromOutput"]
