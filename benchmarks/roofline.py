"""Where scene W's render spends its time, against what the machine's memory allows: a
roofline-style account, per level and per step; or the same account of the mesh BVH's casts.

    python benchmarks/roofline.py [--size 512] [--depth 4]
    python benchmarks/roofline.py --gradient [--size 512] [--depth 4]
    python benchmarks/roofline.py --bvh [--coherent]

1. **The machine**: the bandwidth of a streaming XLA program (x <- a x + b in place over 256
   MiB of float32, read once and written once) and of NumPy's one-thread copy between two such
   arrays, medians of 5 calls.
2. **Per level**: `rt.search` and `rt.replay` of scene W (`scene_w.py`) at depth 0 to D
   (medians of 5 steady calls, the depths alternated over 5 rounds, the median round); a
   level's cost is the difference from the depth before, beside its rays (the active slots of
   the search's record).
3. **Per step** of the whole render at depth D (`rt.render`'s program, jitted with the scene
   closed over as the eager call's is): a thunk profile
   (`xla_profile.thunk_times`) grouped by the named scopes the tracer gives its steps (search:
   closest hits, shadow rays, spawning, compaction; replay: hits, shadow rays, shading,
   spawning), with the bytes each thunk moves: its operands and its result in the optimised
   HLO, where an in-place update or a gather counts only the part it touches. Beside them: the
   bandwidth each step reached (bytes over its thread time) and the time its bytes take at the
   machine's bandwidth (the floor).

`--gradient`: the same per-step account (3) of the jitted forward and gradient of
`gradients.py`'s squared-error loss in every float leaf of scene W, and their ratios.

`--bvh`: the closest-hit casts of `bvh_throughput.py` (65,536 random rays, or a camera's with
`--coherent`, on its 81,920-triangle icosphere; packets of 8 and of 1), their thunks' bytes and
times as in 3, the fusions that move the most bytes named, and Embree's rate on the same rays
where embreex (the bench extra) is installed.
"""

import argparse
import collections
import math
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from _timing import median_seconds
from scene_w import scene_w
from xla_profile import CALLS, thunk_times

import raytrace_jax as rt

CONTAINERS = ("while", "conditional", "call")  # thunks that run other thunks
# the named scopes of the tracer's steps, and how the tables name them
STEPS = {"closest": "closest hits", "shadow_rays": "shadow rays", "spawn": "spawning",
         "compaction": "compaction", "hit": "hits", "shading": "shading"}  # fmt: skip
BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4}
BYTES |= {"u32": 4, "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16}


def bandwidth() -> dict[str, float]:
    """GB/s of a streaming XLA program and of NumPy's copy (bytes read plus bytes written)."""
    x = [jnp.ones(64 * 2**20, jnp.float32)]
    axpb = jax.jit(lambda x: 1.0001 * x + 1.0, donate_argnums=0)  # in place: no page faults

    def stream():
        x[0] = axpb(x[0])
        return x[0]

    stream()
    moved = 2 * x[0].nbytes
    xla = moved / median_seconds(stream, 5) / 1e9
    a, b = np.ones(x[0].shape, np.float32), np.ones(x[0].shape, np.float32)
    numpy = moved / median_seconds(lambda: np.copyto(b, a), 5) / 1e9
    return {"XLA, x <- a x + b in place": xla, "NumPy copy, one thread": numpy}


def rays_searched(paths: rt.Paths) -> int:
    """Active slots of every level of a search's record (the rays it traced)."""
    record = paths.record
    levels = [*record.head, *([] if record.body is None else [record.body])]
    return int(sum(int(jnp.sum(level.active)) for level in levels))


def per_level(scene: rt.Scene, depth: int, rounds: int = 5) -> list[tuple]:
    """(level, rays, search s, replay s) of each level, as differences over depths 0..depth;
    each depth's times the median over `rounds` rounds (the depths alternate within a round)
    of medians of 5 calls."""
    paths = [rt.search(scene, depth=d) for d in range(depth + 1)]
    jax.block_until_ready([rt.replay(scene, p) for p in paths])
    times = np.zeros((rounds, depth + 1, 2))
    for r in range(rounds):
        for d, p in enumerate(paths):
            search = median_seconds(lambda: rt.search(scene, depth=d).record, 5)
            times[r, d] = search, median_seconds(lambda: rt.replay(scene, p), 5)
    t = np.diff(np.median(times, axis=0), axis=0, prepend=0.0)
    rays = np.diff([rays_searched(p) for p in paths], prepend=0)
    return [(d, int(rays[d]), *t[d]) for d in range(depth + 1)]


def _shape_bytes(shape: str) -> int:
    """Bytes of an HLO shape (a tuple's elements summed)."""
    dims = re.findall(r"\b(" + "|".join(BYTES) + r")\[([0-9,]*)\]", shape)
    return sum(BYTES[t] * math.prod(int(n) for n in d.split(",") if n) for t, d in dims)


class Op(NamedTuple):
    """An HLO instruction: its opcode, result bytes, operand names, the computation it calls
    (a fusion's), its parameter number (a parameter's) and its op_name path."""

    opcode: str
    bytes: int
    operands: list[str]
    calls: str | None
    parameter: int | None
    path: str


HEAD = re.compile(r"(ENTRY )?%([\w.\-]+) \(.*\) -> .* \{$")
LINE = re.compile(r"\s*(ROOT\s+)?%([\w.\-]+) = (\(.*?\)|\S+) ([\w\-]+)\(([^)]*)\)")


def computations(hlo: str) -> dict[str, dict[str, Op]]:
    """Each computation of an optimised HLO module by name (the entry one also as "ENTRY"):
    instruction name -> `Op`, its root also under the key "ROOT"."""
    out, current = {}, None
    for line in hlo.splitlines():
        if m := HEAD.match(line):
            current = out.setdefault(m.group(2), {})
            if m.group(1):
                out["ENTRY"] = current
        elif current is not None and (m := LINE.match(line)):
            root, name, shape, opcode, operands = m.groups()
            calls = re.search(r"calls=%([\w.\-]+)", line)
            path = re.search(r'op_name="([^"]*)"', line)
            current[name] = Op(
                opcode,
                _shape_bytes(shape),
                re.findall(r"%([\w.\-]+)", operands),
                calls.group(1) if calls else None,
                int(operands) if opcode == "parameter" else None,
                path.group(1) if path else "",
            )
            if root:
                current["ROOT"] = current[name]
    return out


SLICES = ("dynamic-slice", "slice", "gather")


def moved(op: Op, ops: dict[str, Op], comps: dict) -> int:
    """Bytes a thunk reads and writes. A fusion reads each operand whole, except one it only
    slices or gathers from (then the slices it takes) or updates in place (then nothing: the
    update is its write); it writes its result, or the update of an in-place root. A copy
    reads and writes its result; a bare slice, gather or in-place update what it touches."""
    sizes = [ops[o].bytes if o in ops else 0 for o in op.operands]  # by operand number
    if op.opcode == "copy":
        return 2 * op.bytes
    if op.opcode in SLICES:
        return 2 * op.bytes + sum(sizes[1:])
    if op.opcode in ("dynamic-update-slice", "scatter"):
        return 2 * sum(sizes[1:])
    if op.opcode != "fusion" or op.calls not in comps:
        return op.bytes + sum(sizes)
    inner = comps[op.calls]
    root = inner["ROOT"]
    roots = [inner[r] for r in root.operands] if root.opcode == "tuple" else [root]
    updated = {r.operands[0] for r in roots if r.opcode == "dynamic-update-slice"}
    written = sum(
        inner[r.operands[1]].bytes if r.opcode == "dynamic-update-slice" else r.bytes for r in roots
    )
    read = 0
    for name, param in inner.items():
        if param.parameter is None or name == "ROOT" or name in updated:
            continue
        users = [u for u in inner.values() if name in u.operands]
        if users and all(u.opcode in SLICES and u.operands[0] == name for u in users):
            read += sum(u.bytes for u in users)
        elif param.parameter < len(sizes):
            read += sizes[param.parameter]
    return read + written


def step_of(path: str) -> tuple[str, str]:
    """(stage, step) of an op_name path: search or replay, and the first named step in it."""
    if not path:
        return "unattributed", "ops XLA made without a source (copies, prefix sums)"
    parts = path.split("/")
    stage = next((p for p in parts if p in ("search", "replay")), "neither")
    step = next((STEPS[p] for p in parts if p in STEPS), None)
    if step is None:
        step = "the rest" if stage == "neither" else "loop control, the buffers' reads and writes"
    return stage, step


def traffic(fn, args: tuple, group) -> tuple[dict, float, float]:
    """Thread-ns and bytes per call of the jitted `fn(*args)`'s thunks, summed by
    `group(name, op)`; its wall seconds (median of 5); and the most runs of one thunk a call
    (a loop's steps)."""
    comps = computations(fn.lower(*args).compile().as_text())
    ops = {name: op for comp in comps.values() for name, op in comp.items() if name != "ROOT"}
    ns, count = thunk_times(fn, args)
    by = collections.defaultdict(lambda: [0.0, 0.0])
    for name, t in ns.items():
        op = ops.get(name)
        if op is not None and op.opcode in CONTAINERS:  # their thunks are counted inside
            continue
        key = ("unattributed", "thunks not in the HLO") if op is None else group(name, op)
        by[key][0] += t / CALLS
        by[key][1] += 0 if op is None else moved(op, ops, comps) * count[name] / CALLS
    return by, median_seconds(lambda: fn(*args), 5), max(count.values()) / CALLS


def bvh_casts(coherent: bool, peak: float) -> None:
    """The `--bvh` account: for packets of 8 and 1, `bvh_throughput.py`'s jitted closest-hit
    casts of its 65,536 rays (random, or a camera's) on its 81,920-triangle icosphere, by
    thunk; then Embree's rate on the same rays, where embreex is installed."""
    import trimesh
    from bvh_throughput import camera_rays, caster, embree_cast, random_rays

    from raytrace_jax.geometry import _bvh

    ball = trimesh.creation.icosphere(subdivisions=6)
    o, d = (camera_rays if coherent else random_rays)(65536)
    rays = (jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32))
    rates = {}
    for packet in (8, 1):
        _bvh.PACKET = packet
        fn = caster(rt.TriangleMesh(ball.vertices, ball.faces))
        print(
            f"\nclosest hits of {len(o):,} {'camera' if coherent else 'random'} rays, packets of {packet}"
        )
        by, wall, steps = traffic(
            fn, rays, lambda name, op: ("bvh", op.opcode if op.opcode != "fusion" else name)
        )
        top = dict(sorted(by.items(), key=lambda kv: -kv[1][1])[:8])  # the most bytes
        rest = [sum(v[i] for k, v in by.items() if k not in top) for i in (0, 1)]
        print_table({**top, ("bvh", "the other thunks"): rest}, wall, peak, len(o), ("", "thunk"))
        print(f"the traversal loop's steps a call (the most runs of one thunk): {steps:,.0f}")
        rates[f"packets of {packet}"] = len(o) / wall / 1e6
    try:
        rates["Embree (through trimesh)"] = len(o) / embree_cast(ball, o, d)[0] / 1e6
    except ImportError:
        print("embreex is not installed (the bench extra): no Embree figure")
    print("\n" + "; ".join(f"{k} {v:.3f} Mrays/s" for k, v in rates.items()))


def gradient_traffic(scene: rt.Scene, depth: int, peak: float) -> None:
    """The `--gradient` account: the jitted forward and gradient of `gradients.py`'s
    squared-error loss in every float leaf of `scene` (both with those leaves traced), by step,
    and their ratios."""
    from gradients import squared_error

    params, forward, loss = squared_error(scene, depth)
    totals = {}
    for name, fn in (("forward", jax.jit(forward)), ("gradient", jax.jit(jax.grad(loss)))):
        print(f"\n{name}, every float leaf traced")
        by, wall, _ = traffic(fn, (params,), lambda n, op: step_of(op.path))
        print_table(by, wall, peak, None, ("stage", "step"))
        totals[name] = (wall, sum(v[1] for v in by.values()))
    (fw, fb), (gw, gb) = totals["forward"], totals["gradient"]
    print(f"\ngradient / forward: time {gw / fw:.2f}x, bytes moved {gb / fb:.2f}x")


def print_table(by: dict, wall: float, peak: float, rays, header: tuple[str, str]) -> None:
    """The per-group table and the summary line of a `traffic` result, the floor at the
    bandwidth `peak` GB/s, and the bytes a ray of `rays` (None: not said)."""
    thread, total = sum(v[0] for v in by.values()), sum(v[1] for v in by.values())
    print(f"| {header[0]} | {header[1]} | thread ms | share | MB moved | GB/s reached | floor ms |")
    print("|---|---|---|---|---|---|---|")
    for (a, b), (t, moved_) in sorted(by.items(), key=lambda kv: -kv[1][0]):
        reached = moved_ / t if t else 0.0
        row = f"| {a} | {b} | {t / 1e6:.1f} | {t / thread:.0%} | {moved_ / 1e6:.0f} |"
        print(f"{row} {reached:.1f} | {1e3 * moved_ / peak / 1e9:.1f} |")
    floor = total / peak / 1e9
    print(
        f"\nwall {1e3 * wall:.0f} ms a call, {thread / 1e6:.0f} thread-ms ({thread / 1e9 / wall:.2f}"
        f" cores busy); {total / 1e6:.0f} MB moved, {total / thread:.1f} GB/s per busy thread; "
        f"the floor at {peak:.1f} GB/s: {1e3 * floor:.0f} ms (the wall: {wall / floor:.1f}x it)"
        + ("" if rays is None else f"; {total / rays / 1e3:.1f} kB moved a ray ({rays:,} rays)")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--depth", type=int, default=4)
    parser.add_argument("--bvh", action="store_true", help="the mesh BVH's casts instead")
    parser.add_argument(
        "--gradient", action="store_true", help="the gradient of every float leaf instead"
    )
    parser.add_argument("--coherent", action="store_true", help="with --bvh: a camera's rays")
    args = parser.parse_args()
    peaks = bandwidth()
    peak = max(peaks.values())
    print("machine bandwidth: " + "; ".join(f"{k} {v:.1f} GB/s" for k, v in peaks.items()))
    if args.bvh:
        return bvh_casts(args.coherent, peak)
    if args.gradient:
        return gradient_traffic(scene_w(args.size), args.depth, peak)
    scene = scene_w(args.size)
    print(
        f"scene W, {args.size}x{args.size}, depth {args.depth}, float32, {jax.devices()[0].device_kind}"
    )
    print("\n| level | rays | search ms | replay ms | ns a ray |\n|---|---|---|---|---|")
    levels = per_level(scene, args.depth)
    for level, rays, search, replay in levels:
        each = 1e9 * (search + replay) / max(rays, 1)
        print(f"| {level} | {rays:,} | {1e3 * search:.1f} | {1e3 * replay:.1f} | {each:.0f} |")
    # the program `rt.render` runs: jitted with the scene closed over, so that its known values
    # shape the program as they do eagerly
    render = jax.jit(lambda: rt.render(scene, depth=args.depth))
    print()
    by, wall, _ = traffic(render, (), lambda name, op: step_of(op.path))
    print_table(by, wall, peak, sum(row[1] for row in levels), ("stage", "step"))


if __name__ == "__main__":
    main()
