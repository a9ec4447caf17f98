"""What keeps start-up short must not change what the simulator computes or reports."""

import ast
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import taichi as ti

import taichi_vehicle as tv
from taichi_vehicle.sim import frontend_cache as _frontend_cache
from taichi_vehicle.sim.fields import Lanes
from taichi_vehicle.ground import GroundExpressionError, parse_ground


@ti.func
def _sample_func(a, b: ti.template()):
    """A function with multi-line statements, a loop and an if (all kinds of positions)."""
    s = a * 0.0
    for i in ti.static(range(b)):
        if i % 2 == 0:
            s += (a * i
                  + 1.0)
    return s


def test_memoised_position_info_is_the_original_text(f64):
    """The cached get_pos_info returns exactly what Taichi's own returns, node by node."""
    from taichi.lang import kernel_impl
    from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext

    assert _frontend_cache.apply()
    patched = ASTTransformerContext.get_pos_info
    original = _frontend_cache.original_get_pos_info
    assert original is not None and original is not patched
    func = kernel_impl.Func(_sample_func.__wrapped__)
    for _ in range(2):                               # the second pass is served from the cache
        tree, ctx = kernel_impl._get_tree_and_ctx(func, is_kernel=False, args=(1.0, 3))
        nodes = [n for n in ast.walk(tree) if isinstance(n, (ast.stmt, ast.expr))]
        assert len(nodes) > 20
        for n in nodes:
            assert patched(ctx, n) == original(ctx, n)


def test_compile_errors_still_point_at_the_source(f64):
    """An error in a kernel names its file, line and the offending text."""
    f = ti.field(ti.f64, shape=4)

    @ti.kernel
    def broken():
        for i in f:
            f[i] = undefined_name * 2.0  # noqa: F821

    with pytest.raises(Exception) as err:
        broken()
    msg = str(err.value)
    assert "test_startup.py" in msg and "undefined_name" in msg and "^" in msg


def test_put_many_matches_put_and_pads_the_last_pack(f64):
    """One launch for many fields gives the same fields as one from_numpy per field."""
    lanes = Lanes(7, 4)                               # 2 packs, last one padded
    a, b = lanes.field(ti.f64, (3, 2)), lanes.field(ti.i32, ())
    a2, b2 = lanes.field(ti.f64, (3, 2)), lanes.field(ti.i32, ())
    va = np.random.default_rng(1).normal(size=(7, 3, 2))
    vb = np.array([0, -1, 5, 2**30, 7, 1, -2**31 + 1], dtype=np.int32)
    lanes.put_many([(a, va), (b, vb)])
    lanes.put(a2, va)
    lanes.put(b2, vb)
    np.testing.assert_array_equal(a.to_numpy(), a2.to_numpy())
    np.testing.assert_array_equal(b.to_numpy(), b2.to_numpy())
    np.testing.assert_array_equal(lanes.get(a), va)
    np.testing.assert_array_equal(lanes.get(b), vb)
    assert (a.to_numpy()[1, ..., 3] == va[6]).all()   # padding lane = last vehicle


def test_ground_key_ignores_spacing_not_meaning():
    k = parse_ground("z - A*cos(k*x)", ("A", "k")).key
    assert parse_ground("  z-A * cos( (k*x) )", ("A", "k")).key == k
    assert parse_ground("z - A*cos(k*x)", ("k", "A")).key != k          # parameter order
    assert parse_ground("z - A*sin(k*x)", ("A", "k")).key != k


def test_parameter_that_cancels_out_is_refused_when_compiled():
    g = parse_ground("z + 0*A", ("A",))                 # used in the text: the check passes
    with pytest.raises(GroundExpressionError, match="A given but not used"):
        g.H                                             # gone from the expression


def test_warm_start_does_not_import_sympy(tmp_path):
    """With the ground module cached, a run needs no SymPy (its import is ~0.3 s)."""
    code = textwrap.dedent("""
        import sys
        import taichi_vehicle as tv
        tv.init(fp=64)
        sim = tv.Simulator(tv.load_scene("cosine_wave", overrides={"run.duration": 0.02}))
        sim.run()
        print("SYMPY" if "sympy" in sys.modules else "NO-SYMPY")
    """)
    env = dict(os.environ, TAICHI_VEHICLE_CACHE=str(tmp_path / "gr"),
               TI_OFFLINE_CACHE_FILE_PATH=str(tmp_path / "ti"))
    outs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           timeout=300) for _ in range(2)]
    for o in outs:
        assert o.returncode == 0, o.stderr
    assert outs[0].stdout.split()[-1] == "SYMPY"         # first: generated with SymPy
    assert outs[1].stdout.split()[-1] == "NO-SYMPY"      # then imported from the cache


def test_the_kernel_cache_keeps_the_bundled_kinds(f64):
    """tv.init sets Taichi's offline cache limit to 1 GiB (its default of 100 MB evicted the
    kinds of the bundled scenes, and each came back as a cold compile of 10-140 s)."""
    from taichi_vehicle.sim.runtime import KERNEL_CACHE_BYTES
    cfg = ti.lang.impl.current_cfg()
    assert cfg.offline_cache and cfg.offline_cache_max_size_of_files == KERNEL_CACHE_BYTES >= 2**30
