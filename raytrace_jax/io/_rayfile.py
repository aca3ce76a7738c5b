"""The SBT-raytracer `.ray` scene format: a recursive-descent parser that
builds a `Scene`, with `file:line:col` on every error.

Everything is checked on the host before anything is traced: an unknown keyword, a bad value or a
malformed structure raises `SceneError` and no partial scene is returned.
"""

import dataclasses
from pathlib import Path

import jax
import numpy as np

from .._camera import Camera
from .._conventions import LECTURE, UT2026, Conventions
from .._lights import DirectionalLight, PointLight, RectLight, SphereLight, SpotLight
from .._materials import Material
from .._scene import Scene
from .._textures import Texture
from .._validate import FieldError, bound_of
from ..geometry import Box, Cone, Cylinder, Sphere, Square, TriangleMesh, rotate, scale, translate
from ._meshes import load_mesh, vertex_normals
from ._tokens import SceneError, Token, tokenize


@dataclasses.dataclass(frozen=True)
class Compat:
    """How a `.ray` file is read (the switches where the format's versions differ).

    **Attributes:**

    - `kr_defaults_to_ks`: a material's k_r copies k_s when `specular` is parsed (OLD, UW13, UT13).
    - `shininess_scale`: the Phong exponent is `shininess * shininess_scale` (OLD files: 128).
    - `orthogonalize_updir`: build an orthonormal camera frame; False uses the vectors as written.
    - `sampling`: `"center"`, `"corner"` or `"rotated"` pixel samples (see `Camera`).
    - `cone_normal`: `"gradient"` (the true normal) or `"sbt"` (the skeletons' cone normal, whose
      z term is doubled; see `Cone`).
    - `conventions`: the render conventions the scene carries (diffuse, transmission, epsilon).
    """

    kr_defaults_to_ks: bool = False
    shininess_scale: float = 1.0
    orthogonalize_updir: bool = True
    sampling: str = "center"
    cone_normal: str = "gradient"
    conventions: Conventions = LECTURE


PRESETS = {
    # Lecture semantics, orthonormal camera, pixel centres: the documented default.
    "default": Compat(),
    # Reproduces the UT CS354 2026 reference binary.
    "ut2026": Compat(
        orthogonalize_updir=False, sampling="corner", cone_normal="sbt", conventions=UT2026
    ),
    # The older skeletons (UW CSE 457 / CSEP 557 2013, UT 2013): k_r = k_s, RAY_EPSILON 1e-5.
    "uw13": Compat(kr_defaults_to_ks=True, conventions=Conventions(ray_epsilon=1e-5)),
}

# Keywords of student and course extensions, named in the error so users know why a file fails.
EXTENSIONS = {
    "skybox",
    "bump_mapping",
    "metaball",
    "torus_knot",
    "particles",
    "fluid",
    "emitter",
    "warn_light",
    "enable_motion_blur",
    "emission",
    "absorb",
    "diffuse_map",
    "normal_map",
    "csg",
    "texture",
    "cubemap",
    "time",
    "motion",
    "torus",
    "glossiness",
}
MAX_NESTING = 200
# Why some extensions are not read, where the reason is not only "not yet".
WHY_NOT = {
    "bump_mapping": "the format does not pin down a bump map's height scale or which "
    "derivative perturbs the normal",
    "metaball": "an implicit surface, not one of the format's primitives",
    "glossiness": "glossy reflection averages mirror rays perturbed at random (distribution ray "
    "tracing, as COMP4411-Team/Trace does); a Whitted tracer reflects one mirror ray",
}

# The light blocks, and the keys each accepts: key -> (field, "vector" | "number").
LIGHTS = ("point_light", "directional_light", "spot_light", "area_light")
_COLOUR = {"color": ("color", "vector"), "colour": ("color", "vector")}
_ATTENUATION = {
    f"{c}_attenuation_coeff": (c, "number") for c in ("constant", "linear", "quadratic")
}


# The light's field a block key becomes, where the two names differ (for errors at the key).
_LIGHT_FIELD = {
    "size": "angle",
    "coneangle": "angle",
    "cone_angle": "angle",
    "focus_constraint": "exponent",
    "penumbra": "blend",
    "cutoff_distance": "cutoff",
}

# The cone of a `spot_light` in each course dialect of the corpus, by the key that names it:
# its keys, and how they become `SpotLight` fields (angles in degrees, read as each course's
# parser and shading code read them).
SPOT_DIALECTS = {
    # danvim/COMP4411-Trace: `size` the full cone angle, `blend` the smoothstep's share of it
    "size": ("size", "blend"),
    # JiantengChen/HKUST-COMP4411-Trace: the half-angle and Warn's exponent, a hard edge
    "coneangle": ("coneangle", "focus_constraint"),
    # xvjiarui/comp4411-Tracer, WisdomStoneWorshiper/COMP4411-RayTracer: the half-angle, a hard
    # edge (cos a < cos angle is dark)
    "angle": ("angle",),
    # COMP4411-Team/Trace: aimed at `target`; full light within `penumbra`, a smoothstep in cos a
    # out to `cone_angle` (half-angles, defaults 30 and 60), and the window (1 - d / cutoff)^2
    # in place of the attenuation coefficients (`cutoff_distance`, default 50)
    "cone_angle": ("cone_angle", "penumbra", "cutoff_distance", "target"),
}


def light_block_fields(keyword: str) -> dict:
    """The keys of a light block. `spot_light` comes in the dialects of `SPOT_DIALECTS`;
    `area_light` gives a rectangle by a corner `position` and edges `u`, `v`
    (COMP4411-Team/Trace), or a sphere by its centre `position` and `light_radius`
    (chipbuster/p2-raytracer)."""
    keys = dict(_COLOUR)
    if keyword != "directional_light":
        keys |= {"position": ("position", "vector"), **_ATTENUATION}
    if keyword in ("directional_light", "spot_light"):
        keys["direction"] = ("direction", "vector")
    if keyword == "spot_light":
        for key in {k for dialect in SPOT_DIALECTS.values() for k in dialect}:
            keys[key] = (key, "vector" if key == "target" else "number")
    if keyword == "area_light":
        keys |= {"u": ("u", "vector"), "v": ("v", "vector"), "light_radius": ("radius", "number")}
    return keys


def _spot_light(fields: dict) -> SpotLight:
    """The `SpotLight` of a `spot_light` block's fields, in the one dialect its keys name."""
    dialects = [d for d, keys in SPOT_DIALECTS.items() if set(keys) & fields.keys()]
    if len(dialects) != 1:
        names = " or ".join(f"'{k}'" for k in SPOT_DIALECTS)
        if not dialects:
            raise ValueError(f"needs a cone: {names}")
        raise ValueError(f"give the keys of one dialect's cone ({names}), not both")
    dialect = dialects[0]
    if dialect in ("size", "coneangle") and dialect not in fields:  # no default cone
        raise ValueError(f"needs a '{dialect}' (with '{SPOT_DIALECTS[dialect][1]}')")
    if dialect == "size":
        cone = dict(angle=fields.pop("size") / 2, blend=fields.pop("blend", 0.0))
    elif dialect == "coneangle":
        cone = dict(angle=fields.pop("coneangle"), exponent=fields.pop("focus_constraint", 0.0))
    elif dialect == "angle":
        cone = dict(angle=fields.pop("angle"))
    else:
        if ("target" in fields) == ("direction" in fields):
            raise ValueError("needs a 'target' (or a 'direction'), not both")
        if "target" in fields:
            fields["direction"] = np.subtract(fields.pop("target"), fields["position"])
        outer, inner = fields.pop("cone_angle", 60.0), fields.pop("penumbra", 30.0)
        if not outer > 0:
            raise ValueError(f"cone_angle must be > 0, got {outer:g}")
        if not 0 <= inner <= outer:
            raise ValueError(f"penumbra {inner:g} must be in [0, cone_angle {outer:g}]")
        cone = dict(
            angle=outer, blend=1.0 - inner / outer, cutoff=fields.pop("cutoff_distance", 50.0)
        )
        fields = dict(constant=1.0, linear=0.0, quadratic=0.0) | fields
    if "direction" not in fields:
        raise ValueError("needs a 'direction'")
    return SpotLight(**cone, **fields)


def make_light(keyword: str, fields: dict):
    """The light of a parsed block (ValueError for a missing or contradictory field)."""
    required = ("direction", "color") if keyword == "directional_light" else ("position", "color")
    for name in required:
        if name not in fields:
            raise ValueError(f"needs a '{name}'")
    if keyword == "point_light":
        return PointLight(**fields)
    if keyword == "directional_light":
        return DirectionalLight(**fields)
    if keyword == "spot_light":
        return _spot_light(fields)
    position = fields.pop("position")
    if "radius" in fields:
        if {"u", "v"} & fields.keys():
            raise ValueError(
                "give 'u' and 'v' (a rectangle) or 'light_radius' (a sphere), not both"
            )
        return SphereLight(center=position, **fields)
    if not {"u", "v"} <= fields.keys():
        raise ValueError("needs 'u' and 'v' (a rectangle) or a 'light_radius' (a sphere)")
    return RectLight(corner=position, **fields)


_RGB_FIELDS = ("emissive", "ambient", "diffuse", "specular", "reflective", "transmissive")


def _resolve(compat: str | Compat) -> Compat:
    if isinstance(compat, Compat):
        return compat
    if compat not in PRESETS:
        raise ValueError(f"unknown compat preset {compat!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[compat]


def load_scene(
    path: str | Path,
    *,
    compat: str | Compat = "default",
    width: int = 512,
    height: int | None = None,
) -> Scene:
    """Read an SBT `.ray` file into a `Scene`.

    **Arguments:**

    - `compat`: a preset name (`"default"`, `"ut2026"`, `"uw13"`) or a `Compat`.
    - `width`, `height`: image size; `height` defaults to `int(width / aspectratio + 0.5)`.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}:1:1: not a text file ({e.reason} at byte {e.start})") from None
    return parse_scene(text, source=path, compat=compat, width=width, height=height)


def parse_scene(
    text: str,
    *,
    source: str | Path = "<string>",
    compat: str | Compat = "default",
    width: int = 512,
    height: int | None = None,
) -> Scene:
    """Parse the text of a `.ray` file (see `load_scene`); mesh paths are relative to `source`."""
    if "\x00" in text:
        raise SceneError(f"{source}:1:1: not a text file (NUL byte)")
    return _Parser(tokenize(text, source), source, _resolve(compat)).scene(width, height)


@dataclasses.dataclass
class _Primitive:
    """A primitive as parsed, built into a shape once the whole file is read."""

    kind: str
    token: Token
    transform: np.ndarray
    material: dict
    attrs: dict


class _Parser:
    def __init__(self, tokens: list[Token], source, compat: Compat):
        self.tokens, self.pos, self.source, self.compat = tokens, 0, source, compat
        self.camera: dict = {}
        self.camera_token: Token | None = None
        self.lights: list = []
        self.ambient = np.zeros(3)
        self.named: dict[str, dict] = {}
        self.primitives: list[_Primitive] = []
        self.depth = 0

    # -- tokens ---------------------------------------------------------------------------
    def error(self, message: str, token: Token | None = None) -> SceneError:
        t = token or self.peek()
        return SceneError(f"{self.source}:{t.line}:{t.col}: {message}")

    def peek(self, ahead: int = 0) -> Token:
        return self.tokens[min(self.pos + ahead, len(self.tokens) - 1)]

    def next(self) -> Token:
        t = self.peek()
        self.pos = min(self.pos + 1, len(self.tokens) - 1)
        return t

    def at(self, value: str, kind: str | None = None) -> bool:
        t = self.peek()
        return t.value == value and t.kind in ((kind,) if kind else ("punct", "word"))

    def expect(self, value: str, what: str | None = None) -> Token:
        t = self.peek()
        if t.value != value or t.kind not in ("punct", "word"):
            raise self.error(
                f"expected '{value}'{' ' + what if what else ''}, found {t.describe()}"
            )
        return self.next()

    def optional(self, value: str) -> bool:
        if self.at(value, "punct"):
            self.next()
            return True
        return False

    def number(self, what: str) -> float:
        t = self.peek()
        if t.kind != "number":
            raise self.error(f"expected a number for {what}, found {t.describe()}")
        return float(self.next().value)

    def vector(self, n: int, what: str) -> np.ndarray:
        self.expect("(", f"to open the {n} numbers of {what}")
        values = [self.number(what)]
        for _ in range(n - 1):
            self.expect(",", f"between the numbers of {what}")
            values.append(self.number(what))
        self.expect(")", f"after the {n} numbers of {what}")
        return np.array(values)

    def scalar_or_vector(self, n: int, what: str) -> np.ndarray:
        if self.peek().kind == "number":
            return np.full(n, self.number(what))
        return self.vector(n, what)

    def boolean(self, what: str) -> bool:
        t = self.peek()
        if t.kind == "word" and t.value in ("true", "false"):
            self.next()
            return t.value == "true"
        if t.kind == "number":
            return self.number(what) != 0
        raise self.error(f"expected true or false for {what}, found {t.describe()}")

    def identifier(self, what: str) -> str:
        t = self.peek()
        if t.kind in ("word", "string"):
            return str(self.next().value)
        raise self.error(f"expected a name for {what}, found {t.describe()}")

    def unknown(self, t: Token, where: str) -> SceneError:
        if t.kind == "word" and t.value in EXTENSIONS:
            why = f": {WHY_NOT[t.value]}" if t.value in WHY_NOT else ""
            return self.error(
                f"'{t.value}' is an extension of the SBT format that raytrace_jax "
                f"does not support ({where}){why}",
                t,
            )
        return self.error(f"unknown keyword {t.describe()} {where}", t)

    # -- file -----------------------------------------------------------------------------
    def scene(self, width: int, height: int | None) -> Scene:
        t = self.next()
        if t.kind != "word" or t.value != "SBT-raytracer":
            raise self.error(
                f"a .ray file starts with 'SBT-raytracer 1.0', found {t.describe()}", t
            )
        version = self.number("the format version")
        if version > 1.1:
            raise self.error(f"unsupported SBT-raytracer version {version}", t)
        default = self.new_material(None)
        while self.peek().kind != "end":
            t = self.peek()
            if self.optional(";"):
                continue
            if t.kind == "word" and t.value == "camera":
                self.next()
                self.parse_camera(t)
            elif t.kind == "word" and t.value in LIGHTS:
                self.next()
                self.parse_light(t)
            elif t.kind == "word" and t.value == "ambient_light":
                self.next()
                self.parse_ambient()
            elif t.kind == "word" and t.value == "material":
                default = self.material_statement(default)
            else:
                self.element(np.eye(4), default)
        return self.build(width, height)

    # -- blocks ---------------------------------------------------------------------------
    def block(self, what: str, handlers: dict) -> None:
        """`{ key = value [;] ... }` dispatching each key to a handler(token)."""
        self.expect("{", f"to open the {what} block")
        while not self.optional("}"):
            t = self.peek()
            if self.optional(";"):
                continue
            if t.kind == "end":
                raise self.error(f"the {what} block is not closed ('}}' expected)")
            if t.kind != "word" or t.value not in handlers:
                raise self.unknown(t, f"in a {what} block")
            self.next()
            handlers[t.value](t)

    def assign(self) -> None:
        self.expect("=", f"after '{self.tokens[self.pos - 1].value}'")

    def parse_camera(self, token: Token) -> None:
        self.camera_token = self.camera_token or token  # later blocks update earlier ones
        cam = self.camera

        def vec_field(name, n=3):
            def handle(t):
                self.assign()
                cam[name] = (self.vector(n, f"camera {t.value}"), t)
                self.optional(";")

            return handle

        def scalar_field(name):
            def handle(t):
                self.assign()
                cam[name] = (self.number(f"camera {t.value}"), t)
                self.optional(";")

            return handle

        self.block(
            "camera",
            {
                "position": vec_field("position"),
                "viewdir": vec_field("viewdir"),
                "updir": vec_field("updir"),
                "look_at": vec_field("look_at"),
                "quaternian": vec_field("quaternion", 4),
                "quaternion": vec_field("quaternion", 4),
                "aspectratio": scalar_field("aspectratio"),
                "fov": scalar_field("fov"),
            },
        )

    def parse_light(self, token: Token) -> None:
        """A light block: `point_light`, `directional_light`, and the course extensions
        `spot_light` and `area_light` in the dialects of the corpus (`light_block_fields`)."""
        fields: dict = {}

        def once(name, parse):
            def handle(t):
                if name in fields:
                    raise self.error(f"{token.value}: '{t.value}' given twice", t)
                self.assign()
                fields[name] = (parse(t), t)
                self.optional(";")

            return handle

        parsers = {
            "vector": lambda t: self.vector(3, f"{token.value} {t.value}"),
            "number": lambda t: self.number(f"{token.value} {t.value}"),
        }
        keys = light_block_fields(token.value)
        handlers = {key: once(name, parsers[kind]) for key, (name, kind) in keys.items()}
        self.block(token.value, handlers)
        try:
            light = make_light(token.value, {k: v for k, (v, _) in fields.items()})
        except FieldError as e:  # at the field refused
            named = [t for k, (_, t) in fields.items() if _LIGHT_FIELD.get(k, k) == e.field]
            raise self.error(f"{token.value}: {e}", (named or [token])[0]) from None
        except ValueError as e:  # a missing or contradictory field: at the block
            raise self.error(f"{token.value}: {e}", token) from None
        self.lights.append(light)

    def parse_ambient(self) -> None:
        def colour(t):
            self.assign()
            self.ambient = self.ambient + self.vector(3, f"ambient_light {t.value}")
            self.optional(";")

        self.block("ambient_light", {"color": colour, "colour": colour})

    # -- materials ------------------------------------------------------------------------
    def new_material(self, base: dict | None) -> dict:
        if base is not None:
            return {k: v for k, v in base.items() if k != "_name"}
        zero = np.zeros(3)
        return {f: zero for f in _RGB_FIELDS} | {"shininess": 0.0, "index": 1.0}

    def material_statement(self, current: dict) -> dict:
        """`material = { ... } | name` as a statement: returns the new default material."""
        self.expect("material")
        self.assign()
        material = self.material_value(current)
        self.optional(";")
        return material

    def material_value(self, base: dict) -> dict:
        """A material block (a copy of `base` with the listed keys changed) or a name."""
        t = self.peek()
        if t.kind in ("word", "string") and not self.at("{", "punct"):
            name = str(self.next().value)
            if name not in self.named:
                raise self.error(f"unknown material name '{name}'", t)
            return dict(self.named[name], _name=name)
        m = self.new_material(base)

        def rgb(t):
            self.assign()
            value = self.texture(t)
            if value is None:
                value = self.scalar_or_vector(3, f"material {t.value}")
            m[t.value] = value
            if t.value == "specular" and self.compat.kr_defaults_to_ks:
                m["reflective"] = value
            self.optional(";")

        def scalar(t):
            self.assign()
            value = self.texture(t)
            m[t.value] = self.number(f"material {t.value}") if value is None else value
            self.optional(";")

        def name(t):
            self.optional("=")  # NEW writes `name foo;`, OLD `name = foo`
            ident = self.identifier("the material name")
            if ident in self.named:
                raise self.error(f"material '{ident}' is defined twice", t)
            names.append(ident)
            self.optional(";")

        names: list[str] = []
        self.block(
            "material",
            {f: rgb for f in _RGB_FIELDS} | {"shininess": scalar, "index": scalar, "name": name},
        )
        for ident in names:
            self.named[ident] = m
        if names:
            m["_name"] = names[-1]  # the objects made of it answer to the name (`Scene.names`)
        return m

    def texture(self, key: Token) -> Texture | None:
        """`map("file")`, or a bare quoted file name, as a material field's value: the image,
        read now (relative to the scene file's folder). A mapped
        shininess is scaled by 128. None where the value is not a map."""
        t = self.peek()
        if self.at("map", "word"):
            self.next()
            self.expect("(", "after 'map'")
            name = self.identifier("the texture file")
            self.expect(")", "to close map(...)")
        elif t.kind == "string":
            name = str(self.next().value)
        else:
            return None
        path = Path(self.source).parent / name
        if not path.is_file():
            raise self.error(
                f'material {key.value} = map("{name}"): texture file {path} not found', t
            )
        try:
            texture = Texture.read(path)
        except (OSError, ValueError) as e:
            raise self.error(f'material {key.value} = map("{name}"): {e}', t) from None
        if key.value == "shininess":
            texture = Texture(texture.texels * 128.0)
        return texture

    # -- geometry -------------------------------------------------------------------------
    def element(self, matrix: np.ndarray, material: dict) -> None:
        """A primitive, a transform of one element, or a `{ ... }` group."""
        self.depth += 1
        if self.depth > MAX_NESTING:
            raise self.error(f"transforms and groups nested deeper than {MAX_NESTING}")
        t = self.peek()
        if t.kind == "punct" and t.value == "{":
            self.next()
            local = material
            while not self.optional("}"):
                if self.peek().kind == "end":
                    raise self.error("the group is not closed ('}' expected)")
                if self.optional(";"):
                    continue
                if self.at("material", "word"):
                    local = self.material_statement(local)
                else:
                    self.element(matrix, local)
        elif t.kind == "word" and t.value in ("translate", "rotate", "scale", "transform"):
            self.next()
            self.expect("(", f"after '{t.value}'")
            local = self.transform_args(t)
            with np.errstate(over="ignore", invalid="ignore"):  # huge factors: refused as
                composed = matrix @ local  # a non-finite transform when the primitive is built
            self.element(composed, material)
            self.expect(")", f"to close '{t.value}' (it takes exactly one element)")
            self.optional(";")
        elif t.kind == "word" and t.value in ("sphere", "box", "square", "cylinder", "cone"):
            self.next()
            self.primitive(t, matrix, material)
        elif t.kind == "word" and t.value in ("trimesh", "polymesh"):
            self.next()
            self.mesh(t, matrix, material)
        else:
            raise (
                self.unknown(t, "where a scene element was expected")
                if t.kind == "word"
                else (self.error(f"expected a scene element, found {t.describe()}"))
            )
        self.depth -= 1

    def transform_args(self, t: Token) -> np.ndarray:
        what = f"'{t.value}'"
        if t.value == "transform":
            rows = []
            for i in range(4):
                rows.append(self.vector(4, f"row {i + 1} of {what}"))
                self.expect(",", f"after row {i + 1} of {what}")
            m = np.array(rows)
            if not np.allclose(m[3], [0, 0, 0, 1]):
                raise self.error(f"the last row of {what} must be (0, 0, 0, 1)", t)
            return m
        count = {"translate": 3, "rotate": 4, "scale": 1}[t.value]
        values = []
        for _ in range(count):
            values.append(self.number(f"an argument of {what}"))
            self.expect(",", f"between the arguments of {what}")
        if t.value == "scale" and self.peek().kind == "number":
            values.append(self.number(f"an argument of {what}"))
            self.expect(",", f"between the arguments of {what}")
            values.append(self.number(f"an argument of {what}"))
            self.expect(",", f"between the arguments of {what}")
        if t.value == "translate":
            local = translate(*values)
        elif t.value == "scale":
            if any(v == 0 for v in values):
                raise self.error(f"{what} by zero makes the transform singular", t)
            local = scale(*values)
        else:
            if not any(values[:3]):
                raise self.error(f"{what}: the rotation axis is the zero vector", t)
            local = rotate(values[:3], values[3])
        return np.asarray(local, dtype=np.float64)

    def primitive(self, t: Token, matrix: np.ndarray, material: dict) -> None:
        attrs: dict = {}
        mat = {"value": material}

        def set_material(tok):
            self.assign()
            mat["value"] = self.material_value(material)
            self.optional(";")

        def named(tok):
            self.assign()
            attrs["name"] = self.identifier("the object name")
            self.optional(";")

        def number(tok):
            self.assign()
            value = self.number(f"{t.value} {tok.value}")
            bound = bound_of("Cone", tok.value)  # the constructor's bound, before the clamp
            if bound.breaks(np.asarray(value), np):
                raise self.error(
                    f"{t.value} {tok.value} must be {bound.describe()}, got {value:g}", tok
                )
            attrs[tok.value] = value
            self.optional(";")

        def capped(tok):
            self.assign()
            attrs["capped"] = self.boolean(f"{t.value} capped")
            self.optional(";")

        handlers = {"material": set_material, "name": named}
        if t.value in ("cylinder", "cone"):
            handlers["capped"] = capped
        if t.value == "cone":
            handlers |= {"height": number, "bottom_radius": number, "top_radius": number}
        self.block(t.value, handlers)
        self.primitives.append(_Primitive(t.value, t, matrix, mat["value"], attrs))

    def list_of(self, what: str, item) -> list:
        """`= ( item, item, ... ) ;`: a trimesh block's list of `what`."""
        self.assign()
        self.expect("(", f"to open the {what} list")
        items = []
        if not self.at(")", "punct"):
            items.append(item())
            while self.optional(","):
                items.append(item())
        self.expect(")", f"to close the {what} list")
        self.expect(";", f"after the {what} list (required in trimesh blocks)")
        return items

    def face(self) -> tuple[list[int], Token]:
        """`( i, j, k, ... )`: a face's vertex indices (at least 3 integers) and its token."""
        t0 = self.peek()
        self.expect("(", "to open a face")
        idx = [self.number("a face index")]
        while self.optional(","):
            idx.append(self.number("a face index"))
        self.expect(")", "to close a face")
        if len(idx) < 3:
            raise self.error(f"a face needs at least 3 indices, got {len(idx)}", t0)
        if any(i != int(i) for i in idx):
            raise self.error("face indices must be integers", t0)
        return [int(i) for i in idx], t0

    def mesh(self, t: Token, matrix: np.ndarray, material: dict) -> None:
        attrs: dict = {}
        mat = {"value": material}

        def kept(what, item):  # `what = (item, ...);`, kept with its token
            return lambda tok: attrs.__setitem__(what, (self.list_of(what, item), tok))

        handlers = {
            "points": kept("points", lambda: self.vector(3, "a mesh point")),
            "normals": kept("normals", lambda: self.vector(3, "a mesh normal")),
            "texture_uv": lambda tok: self.list_of("texture_uv", lambda: self.vector(2, "a uv")),
            "faces": kept("faces", self.face),
            "materials": kept("materials", lambda: self.material_value(material)),
        }

        def set_material(tok):
            self.assign()
            mat["value"] = self.material_value(material)
            self.optional(";")

        def gennormals(tok):
            if self.optional("="):  # OLD: gennormals = true
                attrs["gennormals"] = self.boolean("gennormals")
            else:
                attrs["gennormals"] = True
            self.optional(";")

        def named(tok):
            self.assign()
            attrs["name"] = self.identifier("the object name")
            self.optional(";")

        def objfile(tok):
            self.assign()
            attrs["objfile"] = (self.identifier("the mesh file"), tok)
            self.optional(";")

        handlers |= {
            "material": set_material,
            "gennormals": gennormals,
            "name": named,
            "objfile": objfile,
        }
        self.block(t.value, handlers)
        self.primitives.append(_Primitive("mesh", t, matrix, mat["value"], attrs))

    # -- building -------------------------------------------------------------------------
    def material_of(self, m: dict) -> Material:
        fields = dict(m)
        fields.pop("_name", None)
        scale, shininess = self.compat.shininess_scale, fields["shininess"]
        if isinstance(shininess, Texture):
            fields["shininess"] = Texture(shininess.texels * scale)
        else:
            fields["shininess"] = shininess * scale
        return Material(**fields)

    def build(self, width: int, height: int | None) -> Scene:
        camera = self.build_camera(width, height)
        objects, names = [], {}
        for p in self.primitives:
            try:
                built = self.build_primitive(p)
            except SceneError:
                raise
            except ValueError as e:
                raise self.error(f"{p.kind}: {e}", p.token) from None
            for name in {p.attrs.get("name"), p.material.get("_name")} - {None, ""}:
                names.setdefault(name, []).extend(range(len(objects), len(objects) + len(built)))
            objects.extend(built)
        return Scene(
            camera,
            tuple(objects),
            tuple(self.lights),
            ambient=self.ambient,
            conventions=self.compat.conventions,
            names=tuple((name, tuple(sorted(set(i)))) for name, i in sorted(names.items())),
        )

    def build_camera(self, width: int, height: int | None) -> Camera:
        cam = {k: v for k, (v, _) in self.camera.items()}
        token = self.camera_token or self.tokens[0]
        aspect = cam.get("aspectratio", 1.0)
        if not aspect > 0:
            raise self.error("camera aspectratio must be > 0", self.camera["aspectratio"][1])
        if height is None:
            height = max(1, int(width / aspect + 0.5))
        kwargs = dict(
            position=cam.get("position", (0.0, 0.0, 0.0)),
            fov=cam.get("fov"),
            aspect=aspect,
            width=width,
            height=height,
            sampling=self.compat.sampling,
            basis="orthonormal" if self.compat.orthogonalize_updir else "as_written",
        )
        if "quaternion" in cam:
            r, i, j, k = cam["quaternion"]
            m = np.array(
                [
                    [1 - 2 * (i * i + j * j), 2 * (r * i - j * k), 2 * (j * r + i * k)],
                    [2 * (r * i + j * k), 1 - 2 * (j * j + r * r), 2 * (i * j - r * k)],
                    [2 * (j * r - i * k), 2 * (i * j + r * k), 1 - 2 * (i * i + r * r)],
                ]
            )  # the skeleton's Camera::setLook(r, i, j, k); columns are the camera axes
            kwargs |= dict(viewdir=-m[:, 2], updir=m[:, 1])
        if "look_at" in cam:
            kwargs |= dict(look_at=cam["look_at"], updir=cam.get("updir", (0.0, 1.0, 0.0)))
        elif "viewdir" in cam or "updir" in cam:
            kwargs |= dict(
                viewdir=cam.get("viewdir", (0.0, 0.0, -1.0)),
                updir=cam.get("updir", (0.0, 1.0, 0.0)),
            )
        try:
            return Camera(**kwargs)
        except ValueError as e:
            raise self.error(f"camera: {e}", token) from None

    def build_primitive(self, p: _Primitive) -> list:
        material = self.material_of(p.material)
        transform = p.transform
        if p.kind == "sphere":
            return [Sphere(material, transform)]
        if p.kind == "box":
            return [Box(material, transform)]
        if p.kind == "square":
            return [Square(material, transform)]
        if p.kind == "cylinder":
            return [Cylinder(material, transform, capped=p.attrs.get("capped", True))]
        if p.kind == "cone":
            # as the skeleton clamps them (negative radii are refused where they are read)
            r0 = max(p.attrs.get("bottom_radius", 1.0), 1e-4)
            r1 = max(p.attrs.get("top_radius", 0.0), 1e-4)
            return [
                Cone(
                    material,
                    transform,
                    height=p.attrs.get("height", 1.0),
                    bottom_radius=r0,
                    top_radius=r1,
                    capped=p.attrs.get("capped", True),
                    normal=self.compat.cone_normal,
                )
            ]
        return self.build_mesh(p, material)

    def build_mesh(self, p: _Primitive, material: Material) -> list:
        if "objfile" in p.attrs:
            name, tok = p.attrs["objfile"]
            path = Path(self.source).parent / name
            if not path.exists():
                raise self.error(f"objfile: mesh file '{path}' not found", tok)
            mesh = load_mesh(path, material=material, smooth=p.attrs.get("gennormals") or None)
            return [TriangleMesh(mesh.vertices, mesh.faces, mesh.normals, material, p.transform)]
        if "points" not in p.attrs or "faces" not in p.attrs:
            raise self.error(f"{p.token.value} needs 'points' and 'faces'", p.token)
        points = np.array(p.attrs["points"][0], dtype=float).reshape(-1, 3)
        triangles = []
        for idx, tok in p.attrs["faces"][0]:
            if min(idx) < 0 or max(idx) >= len(points):
                raise self.error(f"bad face {tuple(idx)}: {len(points)} points", tok)
            triangles += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
        faces = np.array(triangles, dtype=np.int32).reshape(-1, 3)
        if len(faces) == 0:
            raise self.error(f"{p.token.value} has no faces", p.token)
        normals = None
        for key in ("normals", "materials"):
            if key in p.attrs and len(p.attrs[key][0]) != len(points):
                raise self.error(
                    f"{len(p.attrs[key][0])} {key} for {len(points)} points", p.attrs[key][1]
                )
        if "normals" in p.attrs:
            normals = np.array(p.attrs["normals"][0], dtype=float)
        elif p.attrs.get("gennormals"):
            normals = vertex_normals(points, faces)
        if "materials" not in p.attrs:
            return [TriangleMesh(points, faces, normals, material, p.transform)]
        # Per-vertex materials, blended at each hit; the mesh's own material is their mean.
        vertex = Material.stack([self.material_of(m) for m in p.attrs["materials"][0]])
        mean = jax.tree.map(lambda x: x.mean(axis=0), vertex)
        return [TriangleMesh(points, faces, normals, mean, p.transform, vertex_materials=vertex)]
