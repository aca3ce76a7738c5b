"""Programs kept on disk (`_stored.py`): a later call runs the kept program without tracing,
with the values it is given; traced calls and damaged files take the ordinary path."""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import raytrace_jax as rt
from raytrace_jax import _stored
from raytrace_jax._search import Counts
from raytrace_jax._stored import SUFFIX, keep_programs, run

SLAB = Path(__file__).resolve().parent.parent / "examples" / "scenes" / "glass_slab.ray"


@pytest.fixture
def kept(tmp_path):
    """Programs kept in a fresh folder for the test's duration."""
    keep_programs(tmp_path)
    yield tmp_path
    keep_programs(None)


def new_process():
    """Forget the programs this process loaded, as a new process would not have them."""
    _stored._loaded.clear()


def new_program(traces: list):
    """A jitted program (a fresh object each call, as in a new process) that counts its traces;
    its result holds a tuple, a list and a named tuple."""

    def program(tree, scale):
        traces.append(scale)
        return tree["a"] * scale, [Counts(tree["b"], tree["a"])]

    program.__qualname__ = "program"
    return jax.jit(program, static_argnames="scale")


def test_a_kept_program_runs_without_a_trace_on_the_values_it_is_given(kept):
    traces = []
    tree = {"a": jnp.arange(3.0), "b": jnp.int32(4)}
    first = run(new_program(traces), (tree,), scale=2)
    assert traces == [2] and len(list(kept.glob(f"*{SUFFIX}"))) == 1
    other = {"a": jnp.array([5.0, -1.0, 0.5]), "b": jnp.int32(7)}
    new_process()
    later = run(new_program(traces), (other,), scale=2)  # a new program object: no jit cache
    assert traces == [2]
    np.testing.assert_array_equal(first[0], [0.0, 2.0, 4.0])
    np.testing.assert_array_equal(later[0], [10.0, -2.0, 1.0])
    assert isinstance(later[1], list) and isinstance(later[1][0], Counts)
    assert int(later[1][0].dropped) == 7
    # another static value, shape or dtype is another program
    run(new_program(traces), (tree,), scale=3)
    run(new_program(traces), ({"a": jnp.arange(4.0), "b": jnp.int32(4)},), scale=2)
    run(new_program(traces), ({"a": jnp.arange(3), "b": jnp.int32(4)},), scale=2)
    assert traces == [2, 3, 2, 2] and len(list(kept.glob(f"*{SUFFIX}"))) == 4


def test_a_kept_program_compiles_once_a_process(kept, caplog):
    """The call after the one that kept it, and the calls after one that read it, reuse its
    compiled code (a deserialised program is a new object, whose call compiles anew)."""
    tree = {"a": jnp.arange(3.0), "b": jnp.int32(4)}
    compiled = lambda: sum("Finished XLA compilation" in r.message for r in caplog.records)
    with jax.log_compiles():
        for fresh in (False, True):
            if fresh:
                new_process()
            run(new_program([]), (tree,), scale=5)
            assert compiled() > 0  # the log is read: the first call compiled
            before = compiled()
            for _ in range(3):
                run(new_program([]), (tree,), scale=5)
            assert compiled() == before


def test_traced_arguments_and_no_folder_take_the_ordinary_path(kept):
    traces = []
    tree = {"a": jnp.arange(3.0), "b": jnp.int32(4)}
    jax.jit(lambda t: run(new_program(traces), (t,), scale=2)[0])(tree)
    assert traces == [2] and not list(kept.iterdir())
    keep_programs(None)
    run(new_program(traces), (tree,), scale=2)
    assert traces == [2, 2] and not list(kept.iterdir())


def test_a_damaged_kept_program_is_traced_and_kept_anew(kept):
    traces = []
    tree = {"a": jnp.arange(3.0), "b": jnp.int32(4)}
    run(new_program(traces), (tree,), scale=2)
    (path,) = kept.glob(f"*{SUFFIX}")
    path.write_bytes(b"not a program")
    new_process()
    out = run(new_program(traces), (tree,), scale=2)
    assert traces == [2, 2] and path.stat().st_size > 100
    np.testing.assert_array_equal(out[0], [0.0, 2.0, 4.0])


def test_a_program_export_cannot_write_runs_as_usual_and_is_not_tried_again(kept):
    """A host callback cannot be serialised: the program runs as plain jit, traced once for
    the failed export and once by jit, and no later call tries the export again."""
    traces = []

    def program(x):
        traces.append(1)
        return jax.pure_callback(np.sin, jax.ShapeDtypeStruct(x.shape, x.dtype), x) + 1.0

    program.__qualname__ = "callback_program"
    outs = [run(jax.jit(program), (jnp.arange(3.0),)) for _ in range(3)]
    for out in outs:
        np.testing.assert_allclose(out, np.sin(np.arange(3.0)) + 1.0, rtol=1e-6)
    assert len(traces) <= 2 and not list(kept.iterdir())


def test_an_unwritable_folder_keeps_nothing_on_disk_and_traces_once(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    keep_programs(blocker / "programs")  # a folder below a file cannot be made
    traces, tree = [], {"a": jnp.arange(3.0), "b": jnp.int32(4)}
    try:
        outs = [run(new_program(traces), (tree,), scale=2) for _ in range(3)]
    finally:
        keep_programs(None)
    for out in outs:
        np.testing.assert_array_equal(out[0], [0.0, 2.0, 4.0])
    assert traces == [2] and [p.name for p in tmp_path.iterdir()] == ["file"]


def test_a_render_through_a_kept_program_sees_each_value_it_is_given(kept):
    scene = rt.load_scene(SLAB, width=12, height=10)
    expected = rt.render(scene, depth=2)
    assert len(list(kept.glob(f"*{SUFFIX}"))) == 1
    np.testing.assert_array_equal(rt.render(scene, depth=2), expected)
    changed = eqx.tree_at(lambda s: s.objects[0].material.index, scene, 1.7)
    through_kept = rt.render(changed, depth=2)
    keep_programs(None)
    np.testing.assert_array_equal(through_kept, rt.render(changed, depth=2))
    assert not np.array_equal(through_kept, expected)
    assert len(list(kept.glob(f"*{SUFFIX}"))) == 1


def test_the_key_names_the_program_and_the_code(kept, monkeypatch):
    traces = []
    tree = {"a": jnp.arange(3.0), "b": jnp.int32(4)}
    run(new_program(traces), (tree,), scale=2)
    monkeypatch.setattr(_stored, "_versions", lambda: ("other code",))
    keep_programs(kept)
    run(new_program(traces), (tree,), scale=2)
    assert traces == [2, 2] and len(list(kept.glob(f"*{SUFFIX}"))) == 2
