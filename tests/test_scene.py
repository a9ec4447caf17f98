"""Scene files: strict validation with clear messages, overrides, bundled scenes."""

import pytest

import taichi_vehicle as tv
from taichi_vehicle.config.scene import SCENES_DIR, parse_value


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


# ------------------------------------------------------------------ the ground: file vs overrides
def test_an_override_of_ground_H_wins_over_the_files_kind():
    sc = tv.load_scene("cosine_wave", ['ground.H="z - 0.1*x"'])
    assert sc["ground.kind"] == "custom" and sc["ground.H"] == "z - 0.1*x"
    assert sc.values["ground"]["params"] == {}          # the cosine's A and k are not used
    # the file's params that the new expression uses are kept; overridden ones win
    sc = tv.load_scene("cosine_wave", {"ground.H": "z - A*cos(2*x)"})
    assert sc.values["ground"]["params"] == {"A": 0.5}
    sc = tv.load_scene("cosine_wave", {"ground.H": "z - A*cos(k*x) - B", "ground.params.B": 0.1,
                                       "ground.params.k": 3.0})
    assert sc.values["ground"]["params"] == {"A": 0.5, "k": 3.0, "B": 0.1}
    # kind = 'custom' together with H is one consistent statement
    assert tv.load_scene("plain_ground", {"ground.kind": "custom", "ground.H": "z - 0.2"})[
        "ground.H"] == "z - 0.2"


def test_an_override_of_ground_kind_wins_over_the_files_H(tmp_path):
    p = write(tmp_path, '[ground]\nH = "z - Q*sin(x)"\nparams = { Q = 0.2 }\n')
    sc = tv.load_scene(p, {"ground.kind": "slope"})
    assert sc["ground.kind"] == "slope" and sc["ground.H"] == "z - tan(angle*pi/180)*x"
    assert sc.values["ground"]["params"] == {"angle": 10.0}       # the new kind's defaults
    sc = tv.load_scene(p, {"ground.kind": "cosine", "ground.params.A": 0.3})
    assert sc.values["ground"]["params"] == {"A": 0.3, "k": 1.0}
    # another kind than the file's starts from its own defaults; the same kind keeps the file's
    assert tv.load_scene("downward_slope", {"ground.kind": "cosine"})["ground.params.A"] == 0.5
    assert tv.load_scene("downward_slope", {"ground.kind": "slope"})["ground.params.angle"] == -30.0
    # kind = 'custom' alone keeps the file's expression
    assert tv.load_scene(p, {"ground.kind": "custom"})["ground.H"] == "z - Q*sin(x)"


def test_both_H_and_kind_in_one_source_stay_an_error(tmp_path):
    with pytest.raises(tv.SceneError, match="not both"):
        tv.load_scene("plain_ground", {"ground.kind": "cosine", "ground.H": "z - 0.1*x"})
    both = write(tmp_path, '[ground]\nkind = "cosine"\nH = "z - 0.1*x"\n')
    for ov in (None, {"ground.H": "z - 0.2*x"}, {"ground.kind": "slope"}, {"ground.friction": 0.9}):
        with pytest.raises(tv.SceneError, match="give either ground.kind = 'cosine' or ground.H"):
            tv.load_scene(both, ov)


def test_with_overrides_lets_the_ground_override_win_too(tmp_path):
    sc = tv.load_scene("cosine_wave")
    c = sc.with_overrides({"ground.H": "z - 0.2*x"})
    assert c["ground.kind"] == "custom" and c.values["ground"]["params"] == {}
    back = c.with_overrides({"ground.kind": "cosine"})
    assert back["ground.H"] == sc["ground.H"] and back.values["ground"]["params"] == {"A": 0.5, "k": 1.0}
    assert sc.with_overrides({"ground.params.A": 0.2})["ground.params.A"] == 0.2
    with pytest.raises(tv.SceneError, match="not both"):
        sc.with_overrides({"ground.kind": "plane", "ground.H": "z"})
    with pytest.raises(tv.SceneError, match="ground.H is empty"):
        sc.with_overrides({"ground.H": ""})


@pytest.mark.parametrize("text", ['[ground]\nH = ""\n', "[ground]\nH = '   '\n",
                                  '[ground]\nkind = "cosine"\nH = ""\n'])
def test_an_empty_H_is_an_error_not_the_plane(tmp_path, text):
    msg = err(tmp_path, text)
    assert "s.toml" in msg and "ground.H is empty; give an expression or remove the key to use " \
                               "ground.kind" in msg, msg


def test_H_not_given_uses_the_kind_and_an_empty_override_is_refused():
    assert tv.load_scene("cosine_wave")["ground.H"] == "z - A*cos(k*x)"
    assert tv.load_scene("plain_ground")["ground.H"] == "z"
    with pytest.raises(tv.SceneError, match="ground.H is empty"):
        tv.load_scene("cosine_wave", ['ground.H=""'])


# ------------------------------------------------------------------ warnings, [sweep]
@pytest.mark.parametrize("text", ["", "# only a comment\n", "[run]\n[vehicle]\n", "[ground.params]\n"])
def test_an_empty_scene_file_runs_the_defaults_with_a_warning(tmp_path, text):
    p = write(tmp_path, text)
    sc = tv.load_scene(p)
    assert sc["ground.H"] == "z" and sc["run.vehicles"] == 1
    assert len(sc.warnings) == 1
    w = sc.warnings[0]
    assert f"scene file {p} is empty: running the defaults (plain ground" in w, w
    assert "--set" not in w
    assert "apart from the --set overrides" in tv.load_scene(p, ["ground.friction=0.9"]).warnings[0]
    assert sc.with_overrides({"ground.friction": 0.9}).warnings == sc.warnings


def test_scenes_with_keys_have_no_warnings(tmp_path):
    for n in ("plain_ground", "cosine_sweep", "parabola"):
        assert tv.load_scene(n).warnings == []
    assert tv.load_scene(write(tmp_path, "[run]\nduration = 1.0\n")).warnings == []


def test_has_sweep(tmp_path):
    assert tv.load_scene("cosine_sweep").has_sweep
    assert not tv.load_scene("cosine_wave").has_sweep
    assert not tv.load_scene(write(tmp_path, "[sweep]\n")).has_sweep      # nothing to run
    assert tv.load_scene(write(tmp_path, '[sweep]\nvary = { "ground.friction" = "0.1:1:4" }\n')).has_sweep
    assert tv.load_scene("cosine_sweep").with_overrides({"ground.friction": 0.8}).has_sweep


def test_place_on_ground_is_a_checked_bool(tmp_path):
    assert tv.load_scene("plain_ground")["initial.place_on_ground"] is False
    assert tv.load_scene("parabola")["initial.place_on_ground"] is True
    assert tv.load_scene("plain_ground", ["initial.place_on_ground=true"])["initial.place_on_ground"] is True
    msg = err(tmp_path, "[initial]\nplace_on_ground = 1\n")
    assert "initial.place_on_ground" in msg and "true or false" in msg
