"""Capped cylinders and cones: the interval test (the line's interval in the slab met with the
side's inside, as the box's slab test) against testing the side and each cap apart. Rays that
pass through a rim, and the time of each, in the same process.

    python benchmarks/solid_rims.py [--rays 262144] [--rounds 7] [--size 512]

The error: float32 rays aimed at points of the rims of a tilted capped cylinder and cone, 4,000
from the axis' midpoint (leaving through the rim) and 4,000 from without (entering through it),
that meet nothing (`intersect`).

The time: closest hits of rays over a 4x4 grid of capped cylinders (every object tested), and
`rt.render` and its gradient in every float leaf of `examples/scenes/mesh_and_quadrics.ray`
(`--size`, depth 4), each test compiled apart and called in alternated rounds: medians, and the
per-round ratio.
"""

import argparse
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _timing import variant_seconds

import raytrace_jax as rt
from raytrace_jax._intersect import build_groups, intersect
from raytrace_jax.geometry import _cone
from raytrace_jax.geometry._shape import first_valid

SCENE = Path(__file__).resolve().parent.parent / "examples" / "scenes" / "mesh_and_quadrics.ray"
INTERVAL = _cone._frustum_candidates


def apart(o, d, height, r0, r1, capped, normal_z=1.0):
    """The side's roots whose z lies in [0, height], then each cap's plane where x^2 + y^2 <=
    r^2: each piece decides on its own numbers, so a ray within rounding of a rim can fail
    both."""
    k, (*_, disc), side_t = _cone._side_roots(o, d, height, r0, r1)
    side_z = o[2] + jnp.where(jnp.isfinite(side_t), side_t, 0.0) * d[2]
    side_ok = (disc > 0) & jnp.isfinite(side_t) & (side_z >= 0) & (side_z <= height)
    side_t = first_valid(side_ok, side_t)
    side_p = o[None, :] + jnp.where(side_ok, side_t, 0.0)[:, None] * d[None, :]
    side_z_n = -normal_z * k * (r0 + k * side_p[:, 2])
    side_n = jnp.stack([side_p[:, 0], side_p[:, 1], side_z_n], axis=-1)
    cap_t, cap_n = [], []
    for z, r, sign in ((0.0, r0, -1.0), (height, r1, 1.0)):
        t, x, y = _cone._cap_plane(o, d, z)
        cap_t.append(first_valid(capped & jnp.isfinite(t) & (x * x + y * y <= r * r), t))
        cap_n.append(jnp.stack([0.0 * x, 0.0 * x, sign + 0.0 * x]))
    t = jnp.concatenate([side_t, jnp.stack(cap_t)])
    return t, jnp.concatenate([side_n, jnp.stack(cap_n)])


TESTS = {"interval": INTERVAL, "side and caps apart": apart}


def using(test):
    """Make `test` the cylinders' and cones' kernel for the programs traced next."""
    _cone._frustum_candidates = test
    jax.clear_caches()


def rim_rays(kind: str, n: int = 4000) -> tuple[rt.Cylinder | rt.Cone, np.ndarray, np.ndarray]:
    """A tilted capped `kind` ("cylinder" or "cone") and float64 rays (2n, 3) aimed at random
    points of its two rims: n from the axis' midpoint, then n from without, towards it."""
    place = rt.rotate((1.0, 2.0, 3.0), 0.7) @ rt.scale(0.8, 0.8, 1.3)
    if kind == "cylinder":
        solid, top = rt.Cylinder(rt.Material(), place, capped=True), 1.0
    else:
        solid, top = rt.Cone(rt.Material(), place, bottom_radius=1.0, top_radius=0.4), 0.4
    rng = np.random.default_rng(0)
    angle, z = rng.uniform(0, 2 * np.pi, n), rng.integers(0, 2, n).astype(float)
    radius = np.where(z == 0, 1.0, top)
    rim = np.stack([radius * np.cos(angle), radius * np.sin(angle), z, np.ones_like(z)], 1)
    to_world = np.asarray(place, np.float64)
    targets, centre = (rim @ to_world.T)[:, :3], (to_world @ [0.0, 0.0, 0.5, 1.0])[:3]
    d = (targets - centre) / np.linalg.norm(targets - centre, axis=1, keepdims=True)
    o = np.concatenate([np.broadcast_to(centre, d.shape), targets + 3.0 * d])
    return solid, o, np.concatenate([d, -d])


def rim_misses(kind: str) -> tuple[int, int]:
    """Of `rim_rays(kind)` in float32, those from inside and those from without that meet
    nothing."""
    solid, o, d = rim_rays(kind)
    groups = build_groups((solid,), (type(solid),), accelerate=False)
    met = jax.jit(lambda o, d: intersect(groups, o, d, 0.0).mask)(*jnp.asarray((o, d), jnp.float32))
    missed = ~np.asarray(met)
    return int(missed[: len(o) // 2].sum()), int(missed[len(o) // 2 :].sum())


def closest_hit_seconds(rays: int, rounds: int) -> dict[str, list[float]]:
    """Each test's closest-hit seconds for rays from above a 4x4 grid of capped cylinders."""
    cylinders = tuple(
        rt.Cylinder(
            rt.Material(),
            rt.translate(float(i % 4) - 1.5, float(i // 4) - 1.5, 0.0) @ rt.scale(0.3, 0.3, 0.8),
        )
        for i in range(16)
    )
    groups = build_groups(cylinders, (rt.Cylinder,), accelerate=False)
    rng = np.random.default_rng(0)
    o = np.c_[rng.uniform(-2, 2, (rays, 2)), np.full(rays, 5.0)]
    d = rng.normal(size=(rays, 3)) * [0.2, 0.2, 0.0] + [0.0, 0.0, -1.0]
    o, d = (jnp.asarray(x, jnp.float32) for x in (o, d / np.linalg.norm(d, axis=1)[:, None]))
    closest_t = lambda g, o, d: intersect(g, o, d, 0.0).t
    build = lambda: jax.jit(closest_t).lower(groups, o, d).compile()
    return variant_seconds(TESTS, using, INTERVAL, build, (groups, o, d), rounds)


def render_seconds(size: int, rounds: int, gradient: bool) -> dict[str, list[float]]:
    """Each test's seconds for `rt.render` of the example scene (or the gradient of its image's
    mean square in every float leaf), per alternated round."""
    scene = rt.load_scene(SCENE, width=size)
    leaves, rest = eqx.partition(scene, eqx.is_inexact_array)
    image = lambda leaves: rt.render(eqx.combine(leaves, rest), depth=4)
    f = jax.grad(lambda leaves: jnp.mean(image(leaves) ** 2)) if gradient else image
    build = lambda: jax.jit(f).lower(leaves).compile()
    return variant_seconds(TESTS, using, INTERVAL, build, (leaves,), rounds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rays", type=int, default=262144)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--size", type=int, default=512, help="the render's width")
    args = parser.parse_args()
    hits = closest_hit_seconds(args.rays, args.rounds)
    print(
        "| test | cylinder: missed from inside, from without (of 4,000 each) | cone: the same ",
        end="",
    )
    print("| 16 cylinders: Mrays/s |\n|---|---|---|---|")
    for name, test in TESTS.items():
        using(test)
        misses = [", ".join(map(str, rim_misses(kind))) for kind in ("cylinder", "cone")]
        rate = args.rays / np.median(hits[name]) / 1e6
        print(f"| {name} | {misses[0]} | {misses[1]} | {rate:.2f} |")
    using(INTERVAL)
    timed = {"closest hits, 16 cylinders": hits}
    for gradient in (False, True):
        what = f"{SCENE.name} {'gradient' if gradient else 'render'}, {args.size} wide, depth 4"
        timed[what] = render_seconds(args.size, args.rounds, gradient)
    for what, t in timed.items():
        ratio = np.asarray(t["interval"]) / np.asarray(t["side and caps apart"])
        print(
            f"{what} ({np.median(t['interval']):.3f} s): interval / apart time, per round "
            f"{ratio.min():.2f} to {ratio.max():.2f}, median {np.median(ratio):.2f}"
        )


if __name__ == "__main__":
    main()
