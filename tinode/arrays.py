"""numpy arrays or torch tensors through one implementation: the pose maths, the flow's conditions
and the solver's bookkeeping run on whichever they are given, tensors on their device.

Functions written with :func:`namespace` use only what numpy and torch spell
the same way (indexing, arithmetic, ``@``, ``stack``/``concatenate``/``where``/
``sqrt``/``einsum`` with positional axes, ``x.sum(-1)``), so a tensor never
leaves its device and a numpy caller sees numpy.
"""

from __future__ import annotations

import functools

import numpy as np

from .kernels import runtime
from .kernels.runtime import beside, is_tensor, torch_module

# beside(arr, like): a numpy constant (a robot's limits, an offset) where ``like`` lives,
# cached per device so it crosses to a GPU once; re-exported for the modules here.
__all__ = ["beside", "cast", "float64", "is_tensor", "namespace"]


def namespace(*xs):
    """torch if any of ``xs`` is a tensor, else numpy."""
    if any(is_tensor(x) for x in xs):
        return torch_module()
    return np


def float64(x):
    """``x`` as float64: a numpy array (from anything array-like) or a tensor on its device."""
    if is_tensor(x):
        return x.to(torch_module().float64)
    return np.asarray(x, dtype=np.float64)


def cast(x, like):
    """``x`` in the dtype of ``like`` (both numpy or both tensors); ``x`` itself when it already is."""
    return x.to(like.dtype) if is_tensor(x) else x.astype(like.dtype, copy=False)


def numpy_on_cpu(fn):
    """Run ``fn`` on numpy views of its CPU-tensor arguments and hand its arrays back as tensors.

    numpy's small-array operations cost about a microsecond, torch's several
    (and a tiny product on two threads of a busy CPU far more), so on a CPU the
    pose maths of a round run in numpy on the very same memory; tensors on a
    GPU go through ``fn`` as they are. The test switch that runs the GPU
    branches on the CPU (``runtime.PASS_TENSORS_ON_CPU``) sends CPU tensors
    through as tensors too.
    """
    def host(x):
        return x.numpy() if is_tensor(x) and x.device.type == "cpu" else x

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if runtime.PASS_TENSORS_ON_CPU or not any(is_tensor(a) and a.device.type == "cpu"
                                                  for a in (*args, *kwargs.values())):
            return fn(*args, **kwargs)
        out = fn(*map(host, args), **{k: host(v) for k, v in kwargs.items()})
        return _tensors(out)
    return wrapper


def _tensors(out):
    # Only called with CPU tensors among the arguments: torch is imported.
    if isinstance(out, np.ndarray):
        return torch_module().from_numpy(np.ascontiguousarray(out))
    if isinstance(out, dict):
        return {k: _tensors(v) for k, v in out.items()}
    if isinstance(out, (list, tuple)):
        return type(out)(_tensors(v) for v in out)
    return out
