"""Ground expressions that used to crash, hang or compile wrongly: each one is now refused
with a GroundExpressionError (a SceneError through the scene layer, ``error: ...`` and exit
2 from the command line) naming what is wrong and where, or works end to end."""

import ast
import hashlib
import time
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

import taichi_vehicle as tv
from taichi_vehicle.ground import GroundExpressionError, ground_module, numpy_function, parse_ground
from taichi_vehicle.ground import compile as gcompile
from taichi_vehicle.ground import expr as gexpr
from taichi_vehicle.config.scene import SceneError, validate


def refused(H, *words, params=()):
    """The message of parse_ground's refusal of H, checked to contain every word."""
    with pytest.raises(GroundExpressionError) as err:
        parse_ground(H, params)
    msg = str(err.value)
    for w in words:
        assert w in msg, msg
    assert "Traceback" not in msg
    return msg


def refused_by_scene(H, *words):
    with pytest.raises(SceneError) as err:
        validate({"ground": {"H": H}})
    msg = str(err.value)
    assert "ground.H" in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh, empty cache of generated ground modules."""
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


# ------------------------------------------------------------------ non-finite constants
@pytest.mark.parametrize("H, words", [
    ("z - 1/(x-x)", ["division by zero", "zoo", "'1/(x-x)'", "column 5"]),
    ("z - (x-x)/(y-y)", ["undefined", "nan", "'(x-x)/(y-y)'"]),
    ("z - tan(pi/2)*x", ["division by zero", "'tan(pi/2)'"]),
    ("z - sqrt(-x**2)", ["imaginary", "'sqrt(-x**2)'", "I*Abs(x)"]),
    ("z - 1e300*x*1e300", ["beyond float64", "1.0e+600"]),
    ("z - (y-y)**x", ["gradient dH/dx", "nan", "'(y-y)**x'"]),       # only the gradient is bad
])
def test_expressions_sympy_makes_infinite_or_complex_are_refused(cache, H, words):
    refused(H, *words)
    refused_by_scene(H, *words)


@pytest.mark.parametrize("H, words", [
    ("z - 1e400*x", ["'1e400'", "not finite in float64", "column 5"]),
    ("z - 1" + "0" * 400 + "*x", ["not finite in float64"]),
    ("z - 1" + "0" * 5000 + "*x", ["number too long"]),
    ("z - 1/0", ["division by zero", "'1/0'"]),
    ("z - 0/0*x", ["division by zero", "'0/0'"]),
    ("z - 1e300*1e300*x", ["overflows float64", "'1e300*1e300'"]),
    ("z - exp(1000)*x", ["overflows float64", "'exp(1000)'"]),
    ("z - log(0)*x", ["undefined", "'log(0)'"]),
    ("z - sqrt(-1)*x", ["undefined", "'sqrt(-1)'"]),
    ("z - acos(2)*x", ["undefined", "'acos(2)'"]),
    ("z - (-8)**(1/3)*x", ["not a real number", "'(-8)**(1/3)'"]),
    ("z - 1j*x", ["only real numbers", "'1j'"]),
])
def test_non_finite_constants_are_refused_at_parse_time(H, words):
    # symbolic=False: refused by the parser itself, before SymPy sees anything
    with pytest.raises(GroundExpressionError) as err:
        parse_ground(H, (), symbolic=False)
    for w in words:
        assert w in str(err.value), str(err.value)
    refused_by_scene(H, *words)


# ------------------------------------------------------------------ exponents
def test_huge_exponents_are_refused_quickly():
    for H, words in [("2**2**2**2**2", ["exponent 65536", f"MAX_EXPONENT = {gexpr.MAX_EXPONENT}"]),
                     ("z - 2**2**2**2**2", ["exponent 65536", "'2**2**2**2**2'"]),
                     ("z - 9**9**9", ["exponent 3.8742e+08", "MAX_EXPONENT = 64", "'9**9**9'"]),
                     ("z - x**9**9**9", ["MAX_EXPONENT = 64"]),
                     ("z - x**65", ["exponent 65", "'x**65'"]),
                     ("z - x**-64.5", ["exponent -64.5"]),
                     ("z - 10.0**400*x", ["exponent 400"]),
                     ("z - ((x**64)**64)**2", ["MAX_EXPONENT_PRODUCT = 4096", "8192"])]:
        t = time.perf_counter()
        refused(H, *words)
        refused_by_scene(H, *words)
        assert time.perf_counter() - t < 5.0, H     # a hang guard: SymPy used to run forever


def test_exact_coefficients_beyond_float64_are_refused_quickly(cache):
    big = "1" + "0" * 300
    for H in ["z - ((2*x)**64)**64", f"z - (({big}*x)**64)**64", f"z - ((x/{big})**64)**64",
              f"z - ({big}*x)**64*({big}*x)**64"]:
        t = time.perf_counter()
        refused(H, "beyond float64")
        assert time.perf_counter() - t < 5.0, H


def test_exponents_within_the_bounds_work(cache):
    for H in ["z - x**64", "z - x**-64", "z - (x**8)**8", "z - 0.1*x**(1/3)", "z - x**y",
              "z - 2**x", "z - exp(x)**64"]:
        parse_ground(H, ())


# ------------------------------------------------------------------ size and depth
def test_size_and_depth_limits_are_refused_naming_the_limit():
    refused("z" + "+x" * 30000, f"MAX_CHARS = {gexpr.MAX_CHARS}", "60001 characters")
    refused("z" + "+x*y" * 5000, f"MAX_NODES = {gexpr.MAX_NODES}")
    refused("z - " + "(" * 40 + "x" + ")" * 40, f"MAX_DEPTH = {gexpr.MAX_DEPTH}", "'('")
    refused("z - " + "sin(" * 2500 + "x" + ")" * 2500, "MAX_DEPTH = 32")      # 10,000 characters
    refused("z - x" + "**x" * 3300, "MAX_DEPTH = 32", "'**'")                 # 10,000 characters
    refused_by_scene("z - " + "sin(" * 2500 + "x" + ")" * 2500, "MAX_DEPTH = 32")
    msg = refused_by_scene("z" + "+x*y" * 5000, "MAX_NODES")
    assert len(msg) < 600, msg                      # the expression is shortened in the message


def test_long_flat_expressions_parse_without_recursion(cache):
    """A chain of + - (or * /) is one level however long: 10,000-character sums, products
    and sign runs, which overflowed Python's recursion before, are fine."""
    for H in ["z" + "+x" * 5000, "z - y" + "*x" * 4998, "z - " + "-" * 10000 + "x",
              "z - " + " + ".join(f"{i}*x*y" for i in range(1010))]:
        assert len(H) >= 10000
        g = parse_ground(H, ())
        assert g.key and g.H.has(g.symbols["z"])


# ------------------------------------------------------------------ z, empty
@pytest.mark.parametrize("H", ["x", "0", "sin(x)*y", "A*x"])
def test_ground_without_z_is_refused(H):
    params = ("A",) if "A" in H else ()
    msg = refused(H, "does not depend on z", params=params)
    assert "H(x, y, z) = 0" in msg
    if not params:
        refused_by_scene(H, "does not depend on z")


@pytest.mark.parametrize("H", ["z - z + x", "x + 0*z", "z*0 + 1"])
def test_ground_whose_z_cancels_is_refused(cache, H):
    refused(H, "does not depend on z", "SymPy simplifies it to")
    refused_by_scene(H, "does not depend on z")


def test_empty_expression_is_refused_not_taken_for_the_plane():
    for H in ["", "   ", "\n"]:
        refused(H, "empty expression")
        refused_by_scene(H, "empty")
    assert validate({"ground": {}})["ground.kind"] == "plane"     # H not given: the kind


def test_command_line_reports_a_bad_ground_without_a_traceback(tmp_path, capsys):
    from taichi_vehicle.cli.app import main
    path = tmp_path / "bad.toml"
    path.write_text('[ground]\nH = "z - 1/(x-x)"\n')
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "division by zero" in err and "Traceback" not in err


# ------------------------------------------------------------------ the cache
def test_cache_name_follows_the_generator_and_skips_sympy_checks_once_written(cache, f64):
    g = parse_ground("z - 0.25*cos(3*x)*sin(y)", ())
    mods = gcompile.GENERATOR_MODULES
    hashed = {m.__name__.rpartition(".")[2] for m in mods}
    assert {"parse", "symbolic", "codegen"} <= hashed
    for m in mods:                  # what the generator imports from the package is hashed too
        for node in ast.walk(ast.parse(Path(m.__file__).read_text())):
            if isinstance(node, ast.ImportFrom) and node.level and node.module != "compile":
                assert node.module in hashed, (m.__name__, node.module)
    h = hashlib.sha256()
    for m in mods:
        h.update(hashlib.sha256(Path(m.__file__).read_bytes()).digest())
    digest = h.hexdigest()[:8]
    assert gcompile.module_name(g).endswith(f"_{digest}")        # changed generator: new name
    assert not gcompile.is_cached(g)
    ground_module(g)
    assert gcompile.is_cached(g) and (cache / "grounds" / f"{gcompile.module_name(g)}.py").is_file()
    # symbolic=False defers the SymPy checks to the first use of the symbolic form
    lazy = parse_ground("z - 1/(x-x)", (), symbolic=False)
    with pytest.raises(GroundExpressionError, match="division by zero"):
        lazy.H


def test_generated_lines_stay_short_and_shallow():
    H = "z - " + " - ".join(f"0.5*sin({i}*x + {i}*y)*cos(y)" for i in range(1, 301))
    src = gexpr.taichi_source(parse_ground(H, ()))
    body = [ln for ln in src.splitlines() if ln.startswith("    ")]
    assert max(map(len, body)) < 3000               # Taichi re-wraps lines of 9,999 characters
    import ast
    for ln in body:
        tree = ast.parse(ln.strip().removeprefix("return "))
        depth, stack = 0, [(tree, 1)]
        while stack:
            node, d = stack.pop()
            depth = max(depth, d)
            stack.extend((c, d + 1) for c in ast.iter_child_nodes(node))
        assert depth < 3 * gexpr.STMT_DEPTH, ln[:80]


# ------------------------------------------------------------------ a 1,000-term ground
N_TERMS = 1000
COEF = [0.001 * i for i in range(1, N_TERMS + 1)]
BIG = "z - " + " - ".join(f"{c}*sin({i}*x)" for i, c in enumerate(COEF, 1))


def test_thousand_term_ground_compiles_steps_and_matches_numpy(tmp_path, monkeypatch, f64):
    monkeypatch.setenv("TAICHI_VEHICLE_CACHE", str(tmp_path / "cache"))
    assert len(BIG) > 20000
    times = {}
    t = time.perf_counter()
    path = tmp_path / "big.toml"
    path.write_text(f'[ground]\nH = "{BIG}"\n[run]\nduration = 0.02\n')
    scene = tv.load_scene(path)                     # parse and SymPy checks
    times["load_scene"] = time.perf_counter() - t
    g = scene.ground_expr
    t = time.perf_counter()
    mod = ground_module(g)                          # gradient, CSE, printing
    times["generate"] = time.perf_counter() - t

    n = 33
    rng = np.random.default_rng(3)
    pts = rng.uniform(-3, 3, size=(n, 3))
    xs = ti.field(ti.f64, shape=(n, 3))
    out = ti.field(ti.f64, shape=(n, 4))
    xs.from_numpy(pts)

    @ti.kernel
    def evaluate():
        for i in range(n):
            q = mod.ground_prep(ti.Matrix([[0.0]]))
            zero = ti.Vector([0.0])
            H, Hx, Hy, Hz = mod.ground_H_grad(ti.Vector([xs[i, 0]]), ti.Vector([xs[i, 1]]),
                                              ti.Vector([xs[i, 2]]), q, zero, zero, zero)
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = H[0], Hx[0], Hy[0], Hz[0]

    t = time.perf_counter()
    evaluate()
    times["compile_and_evaluate"] = time.perf_counter() - t
    got = out.to_numpy()
    ref = np.stack(numpy_function(g)(pts[:, 0], pts[:, 1], pts[:, 2], np.zeros((n, 1))), axis=1)
    k = np.arange(1, N_TERMS + 1)
    c = np.array(COEF)
    direct = np.stack([pts[:, 2] - np.sin(np.outer(pts[:, 0], k)) @ c,
                       -np.cos(np.outer(pts[:, 0], k)) @ (c * k), np.zeros(n), np.ones(n)], axis=1)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(got, direct, rtol=1e-9, atol=1e-8)

    t = time.perf_counter()
    sim = tv.Simulator(tv.load_scene(path), n_vehicles=1)
    sim.step(10)
    times["simulator_compile_and_step"] = time.perf_counter() - t
    st = sim.body_state()
    assert sim.step_count == 10
    assert all(np.isfinite(np.asarray(v, dtype=float)).all() for k_, v in st.items()
               if np.asarray(v).dtype.kind == "f")
    print("1,000-term ground, seconds:", {k_: round(v, 1) for k_, v in times.items()})


@pytest.mark.parametrize("H, params", [
    ("z - A*cos(k*x)", {"A": 0.5, "k": 1.3}),
    ("z - c*sqrt(x**2 + y**2) + x/(1 + y**2) - 2**(x/3) + atan2(y, x + 5)", {"c": 0.4}),
    ("z - tan(angle*pi/180)*x - abs(y)**1.5 + exp(-x*x)*log(2 + sin(y))", {"angle": 10.0}),
    (BIG, {}),
])
def test_dual_function_matches_the_sympy_gradient(H, params):
    """dual_function (forward differentiation of the parsed tree, no SymPy, bounded
    recursion) agrees with numpy_function, also for the 1,000-term sum."""
    g = parse_ground(H, tuple(params), symbolic=False)
    rng = np.random.default_rng(5)
    x, y, z = rng.uniform(-2, 2, size=(3, 50))
    p = np.broadcast_to(np.array(list(params.values()) or [0.0]), (50, max(1, len(params))))
    got = np.stack(gexpr.dual_function(g)(x, y, z, p))
    ref = np.stack(numpy_function(g)(x, y, z, p))
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-10)
