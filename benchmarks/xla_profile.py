"""Where XLA:CPU spends a program's time: the thunks (fusions, scatters, copies) of steady calls,
summed over the runtime's threads, from a `jax.profiler` trace.

    python benchmarks/xla_profile.py bvh [--rays 65536] [--top 25]
    python benchmarks/xla_profile.py render SCENE.ray [--width 512] [--depth 5] [--compat C] [--top 25]
    python benchmarks/xla_profile.py gradient [--width 512] [--depth 5] [--top 25]

`bvh`: closest hits of `benchmarks/bvh_throughput.py`'s random rays on its 81,920-triangle
icosphere. `render`: `rt.render` of a scene file. `gradient`: the jitted gradient of a
squared-error loss of the showcase with respect to every float leaf (`gradients.py`'s). Prints
thread-milliseconds per call beside the call's wall time (their ratio: how many cores the
program keeps busy), each
thunk's share and how often it ran per call; names are those of the optimised HLO (print it
with `jax.jit(f).lower(...).compile().as_text()` to see what a fusion computes).
"""

import argparse
import collections
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
from _timing import median_seconds
from jax.profiler import ProfileData

import raytrace_jax as rt

CALLS = 3


def bvh_call(rays: int):
    """A jitted closest-hit cast and its arguments (bvh_throughput.py's)."""
    import trimesh
    from bvh_throughput import caster, random_rays

    ball = trimesh.creation.icosphere(subdivisions=6)
    o, d = random_rays(rays)
    args = (jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32))
    return caster(rt.TriangleMesh(ball.vertices, ball.faces)), args


def render_call(path: str, width: int, depth: int, compat: str = "default"):
    scene = rt.load_scene(path, compat=compat, width=width)
    return (lambda s: rt.render(s, depth=depth)), (scene,)


def gradient_call(width: int, depth: int):
    """The showcase's jitted gradient and its argument (`gradients.py`'s)."""
    from gradients import squared_error

    params, _, loss = squared_error(rt.showcase_scene(width, width), depth)
    return jax.jit(jax.grad(loss)), (params,)


def thunk_times(fn, args) -> tuple[collections.Counter, collections.Counter]:
    """Nanoseconds and counts per thunk name over CALLS steady calls of fn(*args)."""
    for _ in range(2):  # compile, and (render) the remembered buffer's second compile
        jax.block_until_ready(fn(*args))
    with tempfile.TemporaryDirectory() as tmp:
        jax.profiler.start_trace(tmp)
        for _ in range(CALLS):
            jax.block_until_ready(fn(*args))
        jax.profiler.stop_trace()
        (path,) = Path(tmp).rglob("*.xplane.pb")
        profile = ProfileData.from_file(str(path))
    ns, count = collections.Counter(), collections.Counter()
    for plane in profile.planes:
        for line in plane.lines:
            if "Eigen" not in line.name:  # the runtime's worker threads
                continue
            for event in line.events:
                if event.name.startswith(("ThunkExecutor", "while")):  # containers, not work
                    continue
                ns[event.name] += event.duration_ns
                count[event.name] += 1
    return ns, count


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["bvh", "render", "gradient"])
    parser.add_argument("scene", nargs="?")
    parser.add_argument("--rays", type=int, default=65536)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--depth", type=int, default=5)
    parser.add_argument("--compat", default="default", help="the scene file's dialect")
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args(argv)
    if args.what == "render" and not args.scene:
        parser.error("render needs a scene file")
    if args.what == "bvh":
        fn, fn_args = bvh_call(args.rays)
    elif args.what == "render":
        fn, fn_args = render_call(args.scene, args.width, args.depth, args.compat)
    else:
        fn, fn_args = gradient_call(args.width, args.depth)
    ns, count = thunk_times(fn, fn_args)
    total = sum(ns.values())
    wall_ms = 1e3 * median_seconds(lambda: fn(*fn_args), CALLS)
    print(
        f"{total / CALLS / 1e6:.1f} thread-ms per call, {wall_ms:.1f} ms wall "
        f"({jax.devices()[0].device_kind})"
    )
    print("| thunk | ms per call | share | runs per call |\n|---|---|---|---|")
    for name, t in ns.most_common(args.top):
        print(f"| {name} | {t / CALLS / 1e6:.2f} | {t / total:.1%} | {count[name] / CALLS:.0f} |")


if __name__ == "__main__":
    sys.exit(main())
