"""Scene files: strict validation with clear messages, overrides, bundled scenes."""

import pytest

import taichi_vehicle as tv
from taichi_vehicle.scene import SCENES_DIR, parse_value


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def err(tmp_path, text):
    with pytest.raises(tv.SceneError) as e:
        tv.load_scene(write(tmp_path, text))
    return str(e.value)


def test_every_bundled_scene_validates():
    names = sorted(p.stem for p in SCENES_DIR.glob("*.toml"))
    assert {"plain_ground", "downward_slope", "upward_slope", "cosine_wave", "cone", "parabola"} <= set(names)
    for n in names:
        sc = tv.load_scene(n)
        assert sc.n_frames >= 1 and sc.steps_per_frame >= 1


def test_unknown_key_gets_a_suggestion_and_names_the_file(tmp_path):
    msg = err(tmp_path, "[vehicle]\nwheel_mas = 0.1\n")
    assert "s.toml" in msg and "vehicle.wheel_mas" in msg and "did you mean 'wheel_mass'" in msg


def test_unknown_section_and_ground_param(tmp_path):
    assert "did you mean 'ground'" in err(tmp_path, "[grund]\nfriction = 1\n")
    msg = err(tmp_path, '[ground]\nkind = "cosine"\nparams = { Amp = 0.3 }\n')
    assert "ground.params.Amp" in msg and "did you mean 'A'" in msg


@pytest.mark.parametrize("text, words", [
    ("[vehicle]\nbody_mass = -1.0\n", ["vehicle.body_mass", "-1.0", "> 0"]),
    ("[vehicle]\nwheel_mass = 0\n", ["vehicle.wheel_mass", "> 0"]),
    ("[run]\ndt = 0\n", ["run.dt", "> 0"]),
    ("[vehicle]\nrim_points = 2\n", ["vehicle.rim_points", ">= 3"]),
    ("[vehicle]\nrim_points = 2.5\n", ["vehicle.rim_points", "whole number"]),
    ("[ground]\nfriction = \"high\"\n", ["ground.friction", "expected a number"]),
    ("[run]\nprecision = \"f16\"\n", ["run.precision", "'f32'"]),
    ("[initial]\nposition = [0, 1]\n", ["initial.position", "3 numbers"]),
    ("[run]\ndt = 3e-5\nframe_interval = 0.02\n", ["frame_interval", "whole number of steps"]),
])
def test_values_checked_for_type_and_range(tmp_path, text, words):
    msg = err(tmp_path, text)
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize("expr, token", [
    ('__import__("os").system("echo pwned")', "__import__"),
    ("x.__class__", "x.__class__"),
    ("open('f')", "open"),
    ("z - (lambda: 1)()", "lambda"),
    ("z - [1][0]", "[1]"),
    ("z - eval('1')", "eval"),
])
def test_malicious_expressions_are_refused_naming_the_token(tmp_path, expr, token):
    msg = err(tmp_path, f"[ground]\nH = '''{expr}'''\n")
    assert "ground.H" in msg and token in msg, msg


def test_custom_expression_needs_its_parameters(tmp_path):
    msg = err(tmp_path, '[ground]\nH = "z - Q*x"\n')
    assert "'Q'" in msg and "unknown name" in msg
    msg = err(tmp_path, '[ground]\nH = "z"\nparams = { Q = 1.0 }\n')
    assert "Q" in msg and "not used" in msg
    sc = tv.load_scene(write(tmp_path, '[ground]\nH = "z - Q*sin(x)"\nparams = { Q = 0.2 }\n'))
    assert sc["ground.kind"] == "custom" and sc["ground.params.Q"] == 0.2


def test_overrides_apply_before_validation():
    sc = tv.load_scene("plain_ground", ["ground.friction=0.9", "initial.position=[1, 2, 3]",
                                         'run.precision="f32"', "ground.params.A=0.2",
                                         'ground.kind="cosine"'])
    assert sc["ground.friction"] == 0.9 and sc["initial.position"] == (1.0, 2.0, 3.0)
    assert sc["run.precision"] == "f32" and sc["ground.params.A"] == 0.2
    with pytest.raises(tv.SceneError, match="did you mean 'friction'"):
        tv.load_scene("plain_ground", ["ground.fricton=0.9"])
    with pytest.raises(tv.SceneError, match="expected key=value"):
        tv.load_scene("plain_ground", ["ground.friction"])
    assert parse_value("abc") == "abc" and parse_value("1e-3") == 1e-3


def test_missing_scene_lists_the_bundled_ones():
    with pytest.raises(tv.SceneError, match="cosine_wave"):
        tv.load_scene("cosine_wav")
