"""Fuzzing the parser: any input either parses or raises SceneError, never anything else."""

import os
import re

from conftest import ROOT, SHARED
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import raytrace_jax as rt


def _corpus() -> list[str]:
    files = sorted((ROOT / "examples/scenes").glob("*.ray"))
    if SHARED.exists():  # the real corpus too, where present (small files: parsing stays fast)
        files += [
            p for p in sorted((SHARED / "scenes/sbt").glob("*.ray")) if p.stat().st_size < 4000
        ]
    return [p.read_text(errors="replace") for p in files]


CORPUS = _corpus()
TOKEN = re.compile(
    r"\s+|//[^\n]*|/\*.*?\*/|\"[^\"\n]*\"|[A-Za-z_][\w\-]*|[0-9.\-][0-9.\-e]*|.", re.S
)
EXAMPLES = int(os.environ.get("RAYTRACE_JAX_FUZZ_EXAMPLES", "500"))


@st.composite
def mutated(draw):
    text = draw(st.sampled_from(CORPUS))
    tokens = TOKEN.findall(text)
    kind = draw(
        st.sampled_from(["truncate", "delete", "duplicate", "bytes", "huge", "nest", "swap"])
    )
    i = draw(st.integers(0, max(0, len(tokens) - 1)))
    if kind == "truncate":
        tokens = tokens[:i]
    elif kind == "delete":
        k = draw(st.integers(1, 4))
        del tokens[i : i + k]
    elif kind == "duplicate":
        tokens.insert(i, tokens[i] if tokens else "")
    elif kind == "bytes":
        noise = draw(st.binary(min_size=1, max_size=12)).decode("latin-1")
        tokens.insert(i, noise)
    elif kind == "huge":
        tokens.insert(
            i,
            draw(
                st.sampled_from(
                    [
                        "1e308",
                        "-1e308",
                        "1e400",
                        "nan",
                        "-0",
                        "1e-400",
                        "123456789012345678901234567890",
                    ]
                )
            ),
        )
    elif kind == "nest":
        depth = draw(st.integers(1, 400))
        tokens.insert(i, "translate(0,0,0," * depth + "sphere{}" + ")" * depth)
    else:
        j = draw(st.integers(0, max(0, len(tokens) - 1)))
        if tokens:
            tokens[i], tokens[j] = tokens[j], tokens[i]
    return "".join(tokens)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(mutated())
def test_mutated_files_parse_or_raise_scene_error(text):
    try:
        scene = rt.parse_scene(text, source="fuzz.ray", width=8)
    except rt.SceneError as e:
        assert re.match(r"fuzz\.ray:\d+:\d+: ", str(e)), str(e)
    else:
        assert isinstance(scene, rt.Scene)


@settings(max_examples=50, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes(data):
    text = "SBT-raytracer 1.0\n" + data.decode("latin-1")
    try:
        rt.parse_scene(text, source="fuzz.ray", width=8)
    except rt.SceneError:
        pass
