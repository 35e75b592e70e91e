"""Taichi runtime: pick an arch once, initialize once, say which was chosen; arrays for launches.

:func:`start` initializes on a named arch (tinode.device chooses it); the
first kernel otherwise starts Taichi as ``TINODE_ARCH`` says: ``auto``
(default: a GPU when Taichi finds one, else the CPU), ``cpu``, ``cuda`` or
``vulkan``. Taichi's own start-up print is swallowed so that CSV written to
stdout stays clean; :func:`arch` tells.

Kernel wrappers take numpy arrays or torch tensors and answer in kind:
tensors on the arch's device go to the launch as they are (on CUDA, no copy),
scratch and outputs are allocated beside them (:func:`empty`).
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import sys

import numpy as np

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")   # before Taichi's import, which prints it

import taichi as ti  # noqa: E402
from taichi.lang import impl, kernel_impl  # noqa: E402
from taichi.lang.ast import ast_transformer_utils  # noqa: E402
from taichi.lang.matrix import MatrixType  # noqa: E402
from taichi.lang.misc import is_arch_supported  # noqa: E402
from taichi.lang.util import cook_dtype  # noqa: E402
from taichi.types import ndarray_type, primitive_types, template  # noqa: E402
from taichi.types.utils import is_signed  # noqa: E402


def ti_func(fn):
    """``@ti.func``, for tinode's kernels: the same function, decorated one call deeper.

    Taichi asks of every function it decorates whether it sits in a class body, by
    ``inspect.getframeinfo`` of the frame 3 levels up. For a function defined at a module's
    top that frame is importlib's (``<frozen importlib._bootstrap>``), a file no cache knows,
    so every decoration searched all of ``sys.modules`` (CPython's gh-92041), twice: 20-50 ms
    each once torch's thousand modules are loaded, about 0.6 s to import the kernels. From
    here the frame looked at is the decorating module's own, which ``inspect`` caches after
    its first search. (Taichi's own fix of this check, taichi-dev/taichi#3653, left the
    search; the Taichi fork quadrants reads the line instead, Genesis-Embodied-AI/quadrants#804;
    nothing is filed against Taichi itself.) Not for functions in a ``@ti.data_oriented``
    class: tinode has none.
    """
    return ti.func(fn)


def ti_kernel(fn):
    """``@ti.kernel`` with :class:`Launcher`'s cheap calls, decorated as :func:`ti_func` says."""
    return Launcher(ti.kernel(fn))


def _front_end_workarounds() -> None:
    """Two shortcuts through Taichi 1.7's Python front end, which runs in every process (the
    offline cache skips only the compile): applied once, by :func:`_try_init`, when tinode
    starts Taichi, so that importing tinode changes nothing in Taichi. Each returns what Taichi
    would, and is skipped where a Taichi version lacks what it replaces.

    - Position messages: the front end renders one for nearly every name and statement it
      transforms (for errors, should one come), with a caret line under the source wrapped by
      textwrap: some 13,000 messages, over half of the front end's time on a process's first
      solve. The message keeps its file, line, function and source line; only the caret line
      goes. The same change is proposed in the fork quadrants (Genesis-Embodied-AI/quadrants#804,
      part 2); nothing is filed against Taichi itself.
    - Source reads: Taichi reads a function's source again (inspect's tokenizer over its file)
      every time it inlines the function at a call site, some 160 reads on a first solve. A
      function's source does not change while the process runs, so one read each is kept.
      Nothing is filed against Taichi.
    """
    global _worked_around
    if _worked_around:
        return
    _worked_around = True
    context = getattr(ast_transformer_utils, "ASTTransformerContext", None)
    if context is not None and hasattr(context, "get_pos_info"):
        def get_pos_info(self, node):
            return (f'File "{self.file}", line {node.lineno + self.lineno_offset}, in {self.func.func.__name__}:\n'
                    f"{self.src[node.lineno - 1]}\n")

        context.get_pos_info = get_pos_info
    read = getattr(kernel_impl, "getsourcelines", None)
    if read is not None and not hasattr(read, "cache_info"):
        kernel_impl.getsourcelines = functools.lru_cache(maxsize=None)(read)


_worked_around = False
_ARCHS = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}
_chosen = None


class ArchError(RuntimeError):
    """The requested Taichi arch is unknown or unavailable."""


def _try_init(arch) -> bool:
    # Taichi silently falls back to the CPU when a GPU backend fails, so the
    # arch it ended up on is checked after init.
    _front_end_workarounds()
    ti.set_logging_level(ti.ERROR)
    if not is_arch_supported(arch):
        return False
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(arch=arch, default_fp=ti.f32, default_ip=ti.i32,
                    offline_cache=True, log_level=ti.ERROR)
    except Exception:  # Taichi raises assorted types when a backend is absent
        return False
    return ti.lang.impl.current_cfg().arch == arch


def start(name: str, device: int = 0) -> str:
    """Initialize Taichi on ``name`` ('cpu', 'cuda', 'vulkan'; GPU ``device``) and return it.

    Raises:
        ArchError: it does not start there, or Taichi already runs on another arch.
    """
    global _chosen
    if _chosen is not None:
        if _chosen != name:
            raise ArchError(f"Taichi already runs on {_chosen}, not {name}")
        return _chosen
    if name not in _ARCHS:
        raise ArchError(f"unknown arch {name!r}; choose one of {', '.join(_ARCHS)}")
    if name != "cpu":
        # Taichi's own GPU choice, counted like torch's within CUDA_VISIBLE_DEVICES.
        os.environ["TI_VISIBLE_DEVICE"] = str(int(device))
    if not _try_init(_ARCHS[name]):
        raise ArchError(f"Taichi could not start on {name}")
    _chosen = name
    return name


def started() -> str | None:
    """The arch Taichi was initialized on, or None before the first kernel."""
    return _chosen


def ensure_init() -> str:
    """Initialize Taichi on first use and return the arch name in use."""
    global _chosen
    if _chosen is not None:
        return _chosen
    want = os.environ.get("TINODE_ARCH", "auto").strip().lower() or "auto"
    if want != "auto" and want not in _ARCHS:
        raise ArchError(f"TINODE_ARCH={want!r} is not one of auto, cpu, cuda, vulkan")
    # auto: CUDA or the CPU, where torch and the kernels share one device (Vulkan only when named).
    candidates = ["cuda", "cpu"] if want == "auto" else [want]
    for name in candidates:
        if _try_init(_ARCHS[name]):
            _chosen = name
            return name
    raise ArchError(f"Taichi could not start on {want} (TINODE_ARCH={want})")


def arch() -> str:
    """The arch Taichi runs on (initializing it if needed): 'cpu', 'cuda' or 'vulkan'."""
    return ensure_init()


def on_gpu() -> bool:
    """Whether Taichi runs on a GPU."""
    return ensure_init() != "cpu"


# Tests set this to lay the kernels out as on a GPU (tiles, blocks, workers,
# device-memory scratch) while they run on the CPU, so no GPU branch goes untested.
GPU_LAYOUT_ON_CPU = False


def gpu_layout() -> bool:
    """Whether launches are laid out for a GPU: on one, or forced by :data:`GPU_LAYOUT_ON_CPU`."""
    return on_gpu() or GPU_LAYOUT_ON_CPU


# A CPU launch of at most this many samples runs its loop serially: the parallel loop's hand-off
# to the thread pool cost more than the second thread saved (docs/history.md, "Launch costs").
SERIAL_BELOW = 32


def serial(n: int) -> bool:
    """Whether a launch over ``n`` samples runs its loop serially (:data:`SERIAL_BELOW`; never on a GPU)."""
    return n <= SERIAL_BELOW and not gpu_layout()


# Tensors on the CPU are launched as numpy views: Taichi's launcher handles a
# numpy array with less Python per argument than a tensor. Tests set this to
# launch the tensors themselves, the branch a CUDA device takes.
PASS_TENSORS_ON_CPU = False


def is_tensor(x) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch for numpy callers)."""
    cls = x.__class__
    return cls is not np.ndarray and cls.__module__.startswith("torch") and hasattr(x, "data_ptr")


def torch_module():
    """torch, for a branch that holds a tensor: whoever made the tensor imported it, so this imports
    nothing. The kernels never import torch themselves, so numpy callers never load it."""
    return sys.modules["torch"]


def launchable(x):
    """What a launch takes for array ``x``: a CPU tensor's numpy view (no copy), else ``x`` itself."""
    if is_tensor(x) and x.device.type == "cpu" and not PASS_TENSORS_ON_CPU:
        return x.numpy()
    return x


def empty(like, shape, dtype):
    """An uninitialized array of ``shape`` beside ``like``: a tensor on its device, or a numpy array.

    ``dtype`` is a numpy dtype (float32, float64, int32).
    """
    if is_tensor(like):
        torch = torch_module()
        tdt = {np.dtype(np.float32): torch.float32, np.dtype(np.float64): torch.float64,
               np.dtype(np.int32): torch.int32}[np.dtype(dtype)]
        return torch.empty(shape, dtype=tdt, device=like.device)
    return np.empty(shape, dtype=dtype)


# Entries a cache of held arrays or prepared launches keeps (kept): a loop meets a few shapes or settings.
HELD_SHAPES = 32


def kept(cache: dict, key, make, most: int = HELD_SHAPES):
    """``cache[key]``, made by ``make()`` on first use; a cache of ``most`` entries is emptied first,
    so that calls of ever new shapes do not grow it without end."""
    hit = cache.get(key)
    if hit is None:
        if len(cache) >= most:
            cache.clear()
        hit = cache[key] = make()
    return hit


_beside: dict = {}


def beside(arr, like):
    """Numpy constant ``arr`` where ``like`` lives: itself beside numpy, else a tensor on ``like``'s
    device, cached (a view on the CPU, a copy on a GPU: constants cross the bus once)."""
    if not is_tensor(like):
        return arr
    torch = torch_module()
    key = (id(arr), str(like.device))
    hit = _beside.get(key)
    if hit is None or hit[0] is not arr:
        if len(_beside) > 256:
            _beside.clear()
        # The array is kept with its copy so its id cannot be reused while cached.
        hit = _beside[key] = (arr, torch.from_numpy(np.ascontiguousarray(arr)).to(like.device))
    return hit[1]


class Launcher:
    """A Taichi kernel launched with little Python per call; called exactly as the kernel.

    Taichi's own launcher inspects every argument twice per call (the template
    key, then the launch context) and looks the compiled kernel up again: about
    15-30 us per argument on a 2-core CPU, 0.3-0.8 ms for a 20-43 argument
    kernel, most of a one-target solve. A call whose template values and array
    dtypes and ranks were seen before, with every array a C-contiguous numpy
    array, skips that: the compiled kernel is kept per such signature and the
    context is filled straight from the arrays (10 numpy arrays: 47 us against
    330 us). Anything else (a first call, tensors on a GPU, a non-contiguous
    array) takes Taichi's launcher, which also compiles and checks types.
    """

    def __init__(self, kernel):
        self.kernel = kernel
        self.primal = kernel._primal
        # Per argument: 'template', ('array', element dims), 'float', 'int' or 'uint'.
        self.kinds = []
        for arg in self.primal.arguments:
            anno = arg.annotation
            if isinstance(anno, template):
                self.kinds.append("template")
            elif isinstance(anno, ndarray_type.NdarrayType):
                self.kinds.append(("array", anno.dtype.ndim if isinstance(anno.dtype, MatrixType) else 0))
            elif id(anno) in primitive_types.real_type_ids:
                self.kinds.append("float")
            elif id(anno) in primitive_types.integer_type_ids:
                self.kinds.append("int" if is_signed(cook_dtype(anno)) else "uint")
            else:
                self.kinds.append(None)   # a kind this launcher does not fill: always Taichi's
        self.plain = None not in self.kinds and self.primal.return_type is None and not self.primal.has_print
        self._compiled = {}

    def _signature(self, args):
        key = []
        for kind, a in zip(self.kinds, args):
            if kind == "template":
                key.append(a)
            elif kind.__class__ is tuple:
                if a.__class__ is not np.ndarray or not a.flags.c_contiguous:
                    return None
                key.append(a.dtype.char + str(a.ndim))
        return tuple(key)

    def __call__(self, *args):
        signature = self._signature(args) if self.plain and len(args) == len(self.kinds) else None
        prog = impl.get_runtime().prog
        hit = self._compiled.get((id(prog), signature)) if signature is not None else None
        if hit is None:
            self.kernel(*args)
            if signature is not None:
                t_kernel = self.primal.compiled_kernels[self.primal.ensure_compiled(*args)]
                self._compiled[(id(prog), signature)] = (prog, t_kernel, prog.compile_kernel(
                    prog.config(), prog.get_device_caps(), t_kernel))
            return
        prog, t_kernel, compiled = hit
        prog.launch_kernel(compiled, self._context(t_kernel, args))

    def bind(self, *args):
        """A call of the kernel on these very arrays, repeatable: ``launch()`` runs it again
        with whatever the arrays hold then, the launch context filled once.

        For loops that write new inputs into the same arrays (a control loop), a launch
        then costs Taichi's launch alone. Every array must be a C-contiguous numpy array
        that outlives the returned callable (the context keeps their addresses).
        """
        signature = self._signature(args) if self.plain and len(args) == len(self.kinds) else None
        if signature is None:
            raise ValueError("bind needs the kernel's arguments as C-contiguous numpy arrays and plain values")
        prog = impl.get_runtime().prog
        if (id(prog), signature) not in self._compiled:
            self(*args)   # compiles and keeps the kernel
        prog, t_kernel, compiled = self._compiled[(id(prog), signature)]
        ctx = self._context(t_kernel, args)
        kept = args     # the arrays stay alive as long as the launch may read them

        def launch():
            prog.launch_kernel(compiled, ctx)
            return kept
        return launch

    def _context(self, t_kernel, args):
        """A launch context filled from ``args`` (arrays by address and shape, plain values)."""
        ctx = t_kernel.make_launch_context()
        slot = 0
        for kind, a in zip(self.kinds, args):
            if kind == "template":
                continue
            if kind.__class__ is tuple:
                shape = a.shape[:a.ndim - kind[1]] if kind[1] else a.shape
                ctx.set_arg_external_array_with_shape((slot,), a.ctypes.data, a.nbytes, shape, 0)
            elif kind == "float":
                ctx.set_arg_float((slot,), float(a))
            elif kind == "int":
                ctx.set_arg_int((slot,), int(a))
            else:
                ctx.set_arg_uint((slot,), int(a))
            slot += 1
        return ctx


def launcher(kernel) -> Launcher:
    """Decorator over ``@ti.kernel``: the kernel with :class:`Launcher`'s cheap calls (tinode's own
    kernels take :func:`ti_kernel`, which also decorates cheaply)."""
    return Launcher(kernel)
