"""kernels.runtime: the Launcher's cheap path gives what Taichi's own launcher gives, and is taken;
importing the kernels changes nothing in Taichi, and its front-end shortcuts come with Taichi's start;
the class-body check Taichi makes per decorated function looks at the decorating module (cheap) and
still tells class kernels from others; a kernel's compile error still says where it is; a function's
source, read once, is its source."""

# No "from __future__ import annotations": Taichi reads the kernels' annotations as objects.


import importlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import taichi as ti
from taichi.lang import _wrap_inspect, kernel_impl
from taichi.lang.ast import ast_transformer_utils

import tinode
from conftest import REPO
from reference import pose_matrices, yourdfpy_fk
from tinode.kernels import fk, runtime

runtime.ensure_init()

_vec3 = ti.types.vector(3, ti.f64)


@runtime.launcher
@ti.kernel
def _affine(x: ti.types.ndarray(ndim=2), v: ti.types.ndarray(dtype=_vec3, ndim=1), out: ti.types.ndarray(ndim=2),
            scale: ti.f64, shift: ti.i32, squared: ti.template()):
    # out[i, j] = scale * x[i, j] (squared or not) + shift + the sum of v[i]
    for i, j in ti.ndrange(x.shape[0], x.shape[1]):
        a = x[i, j]
        if ti.static(squared):
            a = a * a
        out[i, j] = scale * a + shift + v[i].sum()


def _expected(x, v, scale, shift, squared):
    return scale * (x * x if squared else x) + shift + v.sum(axis=1, keepdims=True)


def _taichi_calls(monkeypatch, launch):
    """Count the calls that go through Taichi's own launcher."""
    calls = []
    original = launch.kernel

    def counted(*args):
        calls.append(1)
        return original(*args)
    monkeypatch.setattr(launch, "kernel", counted)
    return calls


def test_cheap_path_matches_and_is_taken(monkeypatch, rng):
    calls = _taichi_calls(monkeypatch, _affine)
    for squared in (False, True):
        for rows in (3, 5, 1):                 # shapes change between calls; the signature does not
            x, v = rng.standard_normal((rows, 4)), rng.standard_normal((rows, 3))
            out = np.zeros((rows, 4))
            _affine(x, v, out, 1.5, 2, squared)
            np.testing.assert_allclose(out, _expected(x, v, 1.5, 2, squared), rtol=1e-12)
    # One Taichi launch per template value: the first call compiles, the rest take the cheap path.
    assert len(calls) == 2


def test_other_dtypes_and_layouts_take_taichis_launcher(monkeypatch, rng):
    calls = _taichi_calls(monkeypatch, _affine)
    x, v = rng.standard_normal((4, 4)), rng.standard_normal((4, 3))
    _affine(x, v, np.zeros((4, 4)), 1.0, 0, False)
    before = len(calls)
    # A float32 input is a new signature: Taichi's launcher compiles it once, then the cheap path.
    for _ in range(2):
        out = np.zeros((4, 4), dtype=np.float32)
        _affine(x.astype(np.float32), v, out, 1.0, 0, False)
        np.testing.assert_allclose(out, _expected(x, v, 1.0, 0, False), rtol=1e-5)
    assert len(calls) == before + 1
    # A transposed (Fortran-ordered) view is never passed by pointer: Taichi copies it.
    xt = np.asfortranarray(rng.standard_normal((4, 4)))
    out = np.zeros((4, 4))
    _affine(xt, v, out, 1.0, 0, False)
    np.testing.assert_allclose(out, _expected(xt, v, 1.0, 0, False), rtol=1e-12)
    assert len(calls) == before + 2


def test_fk_through_the_cheap_path_matches_yourdfpy(monkeypatch, rng):
    robot = tinode.load_robot("panda")
    calls = _taichi_calls(monkeypatch, fk._fk_kernel)
    q = robot.uniform(64, rng)
    for _ in range(3):
        pose, _ = fk.forward(robot.chain, q)
    ref = yourdfpy_fk(REPO / "robots" / "panda.urdf", robot.joint_names, robot.ee_links, robot.base, q)
    np.testing.assert_allclose(pose_matrices(pose), ref, rtol=0, atol=1e-12)
    assert len(calls) <= 1      # none when another test already compiled this signature


def test_fields_as_template_arguments(monkeypatch):
    field = ti.field(ti.f64, shape=4)

    @runtime.launcher
    @ti.kernel
    def fill(f: ti.template(), value: ti.f64):
        for i in f:
            f[i] = value

    calls = _taichi_calls(monkeypatch, fill)
    for value in (1.0, 2.0):
        fill(field, value)
        assert field.to_numpy().tolist() == [value] * 4
    # A field is a template argument: hashable, so the cheap path takes it too.
    assert len(calls) == 1


@pytest.mark.parametrize("bad", ["shape", "count"])
def test_errors_come_from_taichi(bad, rng):
    x, v = rng.standard_normal((3, 4)), rng.standard_normal((3, 3))
    _affine(x, v, np.zeros((3, 4)), 1.0, 0, False)
    with pytest.raises(Exception):
        if bad == "shape":
            _affine(x[0], v, np.zeros((3, 4)), 1.0, 0, False)     # ndim 1 for an ndim-2 argument
        else:
            _affine(x, v, np.zeros((3, 4)), 1.0, 0)               # a missing argument


def test_importing_the_kernels_changes_nothing_in_taichi():
    # A fresh process: this one started Taichi above. The shortcuts come with tinode's start of Taichi.
    script = textwrap.dedent("""
        from taichi.lang import _wrap_inspect, kernel_impl
        from taichi.lang.ast import ast_transformer_utils as utils
        from tinode.kernels import fk, refine, runtime

        def state():
            return (kernel_impl.getsourcelines is _wrap_inspect.getsourcelines,
                    utils.ASTTransformerContext.get_pos_info.__module__ == utils.__name__,
                    kernel_impl._inside_class.__module__ == kernel_impl.__name__)

        assert state() == (True, True, True), state()
        runtime.start("cpu")
        assert state() == (False, False, True), state()
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr


def _frames_checked(monkeypatch):
    """The file of each frame Taichi's class-body check looks at, as decorations happen."""
    files = []
    check = kernel_impl._inside_class

    def spy(level_of_class_stackframe):
        files.append(sys._getframe(level_of_class_stackframe).f_code.co_filename)
        return check(level_of_class_stackframe + 1)
    monkeypatch.setattr(kernel_impl, "_inside_class", spy)
    return files


def test_the_class_check_looks_at_the_decorating_module(monkeypatch, tmp_path):
    # At a module's top, ti.func's check would look at importlib's frame (a search of every loaded
    # module); through runtime's decorators it looks at the module's own frame, which inspect caches.
    path = tmp_path / "decorated_here.py"
    path.write_text(textwrap.dedent("""
        import taichi as ti
        from tinode.kernels.runtime import ti_func, ti_kernel

        @ti_func
        def twice(x):
            return 2.0 * x

        @ti_kernel
        def apply(x: ti.types.ndarray(ndim=1)):
            for i in x:
                x[i] = twice(x[i])
    """))
    files = _frames_checked(monkeypatch)
    monkeypatch.syspath_prepend(str(tmp_path))
    decorated_here = importlib.import_module("decorated_here")

    assert files == [str(path), str(path)]
    x = np.ones(3)
    decorated_here.apply(x)
    assert x.tolist() == [2.0, 2.0, 2.0]


def test_class_kernels_are_still_told_apart():
    assert kernel_impl._inside_class.__module__ == kernel_impl.__name__   # Taichi's own check, unpatched

    @ti.data_oriented
    class Scaled:
        def __init__(self, factor):
            self.factor = factor

        @ti.kernel
        def apply(self, x: ti.types.ndarray(ndim=1)):
            for i in x:
                x[i] *= self.factor

    @ti.kernel
    def plain(x: ti.types.ndarray(ndim=1)):
        for i in x:
            x[i] += 1.0

    x = np.ones(3)
    Scaled(3.0).apply(x)      # a class kernel taken for a plain one would miss its ``self``
    plain(x)
    assert x.tolist() == [4.0, 4.0, 4.0]


def test_compile_errors_still_name_file_line_and_source():
    assert ast_transformer_utils.ASTTransformerContext.get_pos_info.__module__ == runtime.__name__

    @ti.kernel
    def broken(x: ti.types.ndarray(ndim=1)):
        for i in x:
            x[i] = not_defined_anywhere + 1.0  # noqa: F821

    with pytest.raises(ti.TaichiNameError) as err:
        broken(np.ones(3))
    message = str(err.value)
    source = "x[i] = not_defined_anywhere + 1.0"
    line = 1 + next(k for k, text in enumerate(open(__file__).read().splitlines()) if source in text)
    assert f'File "{__file__}", line {line}, in broken' in message
    assert source in message and "not_defined_anywhere" in message.splitlines()[-1]


def test_source_reads_are_kept_and_still_right():
    assert kernel_impl.getsourcelines.__wrapped__ is _wrap_inspect.getsourcelines
    func = fk.sincos.func.func   # the Python function under Taichi's Func
    lines, start = kernel_impl.getsourcelines(func)
    assert (lines, start) == _wrap_inspect.getsourcelines(func)
    assert "def sincos" in "".join(lines) and kernel_impl.getsourcelines(func)[0] is lines   # read once
