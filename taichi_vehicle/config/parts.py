"""The parts of a vehicle file (config/vehicle.py): strict tables (unknown keys refused with a
suggestion), the bodies (``[body]`` or ``[[body]]``) and the joints (``[[joint]]``), checked,
every error naming the file, the part and the key."""

from __future__ import annotations

from ..errors import SceneError, suggest
from .schema import NONNEG, POS, Key, check_value

JOINT_KEYS = {
    "name": Key("str", ""),
    "type": Key("str", "ball", choices=("ball", "pin")),
    "bodies": Key("names", None),
    "position": Key("vec3", None),
    "axis": Key("vec3", None),
    "stiffness": Key("float", 1e4, **POS),
    "damping": Key("float", 50.0, **NONNEG),
    "angular_stiffness": Key("float", 1e3, **NONNEG),
    "angular_damping": Key("float", 5.0, **NONNEG),
}
#: a joint's per-vehicle keys, ``vehicle.joint.<k>.<key>``
JOINT_VALUES = ("position", "stiffness", "damping", "angular_stiffness", "angular_damping")
BODY_KEYS = {"name": Key("str", "body"), "mass": Key("float", None, **POS), "com": Key("vec3", None),
             "box": Key("vec3", None), "inertia": Key("vec3", None), "contacts": Key("points", None)}
MAX_CONTACTS = 64
MAX_BODIES = 16


def _points(v, where: str) -> tuple:
    """A list of [x, y, z] points."""
    if not isinstance(v, list) or not v or len(v) > MAX_CONTACTS:
        raise SceneError(f"{where} = {v!r}: expected a list of 1 to {MAX_CONTACTS} points [x, y, z]")
    return tuple(check_value(p, Key("vec3", None), f"{where}[{i}]") for i, p in enumerate(v))


def _names(v, where: str) -> tuple:
    if not isinstance(v, list) or not all(isinstance(n, str) for n in v):
        raise SceneError(f"{where} = {v!r}: expected a list of body names")
    return tuple(v)


def table(raw, keys: dict, where: str) -> dict:
    if not isinstance(raw, dict):
        raise SceneError(f"{where} must be a table")
    for k in raw:
        if k not in keys:
            raise SceneError(f"{where}: unknown key {k!r}{suggest(str(k), list(keys))}; keys are "
                             f"{', '.join(keys)}")
    return {k: (None if raw.get(k) is None and spec.default is None
                else _points(raw[k], f"{where}: {k}") if spec.kind == "points"
                else _names(raw[k], f"{where}: {k}") if spec.kind == "names"
                else check_value(raw.get(k, spec.default), spec, f"{where}: {k}"))
            for k, spec in keys.items()}


def bodies_of(raw, src: str) -> list:
    """``[body]`` (one body) or ``[[body]]`` (several: the first the main body), checked."""
    tables = [raw] if isinstance(raw, dict) else raw
    if not isinstance(tables, list) or not tables:
        raise SceneError(f"{src}: body must be a table [body] or tables [[body]]")
    if len(tables) > MAX_BODIES:
        raise SceneError(f"{src}: {len(tables)} bodies; at most {MAX_BODIES}")
    out = []
    for j, t in enumerate(tables):
        where = f"{src}: [body]" if isinstance(raw, dict) else f"{src}: body {j}"
        b = table(t, BODY_KEYS, where)
        if len(tables) > 1 and "name" not in t:
            raise SceneError(f"{where}: name is required where there are several bodies")
        if b["box"] is not None and b["inertia"] is not None:
            raise SceneError(f"{where}: give box or inertia, not both")
        for k in ("box", "inertia"):
            if b[k] is not None and min(b[k]) <= 0.0:
                raise SceneError(f"{where}: {k} = {list(b[k])}: every value must be > 0")
        if b["inertia"] is not None:
            a, bb, c = b["inertia"]
            if a + bb < c or bb + c < a or a + c < bb:
                raise SceneError(f"{where}: inertia = {[a, bb, c]}: not the moments of a body "
                                 f"(each must be at most the sum of the other two)")
        if j > 0 and b["mass"] is None:
            raise SceneError(f"{where} ({b['name']}): mass is required (only the first body's defaults "
                             f"to vehicle.body_mass)")
        if b["name"] in [o["name"] for o in out]:
            raise SceneError(f"{where}: a second body named {b['name']!r}")
        out.append(b)
    return out


def body_index(name: str, names: list, where: str) -> int:
    if name == "":
        return 0
    if name not in names:
        raise SceneError(f"{where}: body = {name!r}: no such body{suggest(name, names)}; bodies are "
                         f"{', '.join(names)}")
    return names.index(name)


def joints_of(raw, names: list, src: str) -> list:
    if not isinstance(raw, list):
        raise SceneError(f"{src}: joints are [[joint]] tables")
    out = []
    for k, t in enumerate(raw):
        where = f"{src}: joint {k}" + (f" ({t['name']})" if isinstance(t, dict) and t.get("name") else "")
        j = table(t, JOINT_KEYS, where)
        pair = j["bodies"]
        if pair is None or len(pair) != 2:
            raise SceneError(f"{where}: bodies = [\"a\", \"b\"] (the two bodies it joins) is required")
        a, b = (body_index(n, names, where) for n in pair)
        if a == b:
            raise SceneError(f"{where}: bodies = {list(pair)}: a joint joins two different bodies")
        j["bodies"] = (a, b)
        if j["position"] is None:
            raise SceneError(f"{where}: position = [x, y, z] (vehicle frame, m) is required")
        if j["type"] == "pin":
            if j["axis"] is None or sum(c * c for c in j["axis"]) == 0.0:
                raise SceneError(f"{where}: a pin needs axis = [x, y, z] (not zero)")
        elif j["axis"] is not None:
            raise SceneError(f"{where}: axis is a pin's; a ball joint turns freely")
        out.append(j)
    return out


def check_connected(names: list, joints: list, src: str) -> None:
    """Every body reached from the first through joints (one vehicle, not several)."""
    seen, grew = {0}, True
    while grew:
        grew = False
        for j in joints:
            a, b = j["bodies"]
            if (a in seen) != (b in seen):
                seen |= {a, b}
                grew = True
    loose = [names[i] for i in range(len(names)) if i not in seen]
    if loose:
        raise SceneError(f"{src}: bodies {', '.join(loose)} are joined to nothing: add a [[joint]] to "
                         f"{names[0]!r} or a body joined to it")
