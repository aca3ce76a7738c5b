"""Scene W against Mitsuba 3's Whitted in the same run: the forward render, the gradient, the first call.

    python benchmarks/scene_w.py [--size 512] [--depth 4] [--rounds 3] [--reference-spp 16]
                                 [--devices N]
    python benchmarks/scene_w.py --check [--size 128]   (the two images agree; no timing)

Scene W: a diffuse ground, a mirror sphere, a red diffuse sphere and a glass sphere (index 1.5,
Fresnel-weighted reflection and refraction) under one point light, float32. Both renderers run
the same light transport, Whitted's: from each camera ray, follow every reflected and refracted
branch of the mirror and the glass (weighted by F and (1 - F) (eta_i / eta_t)^2) down `--depth`
bounces, and light each diffuse hit by the point light with a shadow ray (the glass casts an
opaque shadow). Mitsuba's side is a vectorised integrator on its `llvm_ad_rgb` variant with its
own `dielectric`, `conductor` and `diffuse` BSDFs, each delta lobe taken in turn (no sampling),
so its image is deterministic but for the pixel jitter. Conventions as in
`fresnel_vs_mitsuba.py`: our k_d is Mitsuba's reflectance rho, our light's colour its intensity
/ pi with attenuation 1 / d^2.

Printed, each a median over `--rounds` alternated rounds of 3 calls after a warm-up:
- ours: the jitted forward, the jitted gradient of a squared-error loss w.r.t. every material
  and light leaf, and each program's first call (trace and compile); with `--devices N`, on N
  CPU devices (`jax_num_cpu_devices`, `devices=jax.devices()`: image rows dealt to the
  devices, each on its own thread, as Mitsuba uses every core);
- Mitsuba: `mi.render` at 1 spp (its first call records and compiles its kernel);
- the ratios per round (ours / Mitsuba), so a change in the machine's load shows as spread;
- the error beside the times: each renderer's 1-spp image against Mitsuba's `--reference-spp`
  render (the pixel integral of the same model), relative RMSE (RMSE / mean).

`--check` shows that the two compute the same image: our 16-spp render against Mitsuba's 64-spp
one, beside Mitsuba's own noise (its 64-spp renders of two seeds against each other), relative
RMSE, and the images' means.

Needs the `bench` extra and a libLLVM >= 17 for Mitsuba's LLVM variant (`vs_mitsuba.mitsuba`).
"""

import argparse

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _timing import median_seconds, seconds
from fresnel_vs_mitsuba import mitsuba_dict, our_scene
from vs_mitsuba import mitsuba
from vs_mitsuba import rmse as relative_rmse

import raytrace_jax as rt

RED = (0.8, 0.2, 0.15)
DIFFUSE = dict(center=(1.6, -0.45, -1.4), radius=0.55)


def scene_w(size: int = 512) -> rt.Scene:
    """Scene W in raytrace_jax: `fresnel_vs_mitsuba.py`'s scene (a diffuse ground, Fresnel
    glass and a mirror under a point light) and a red diffuse sphere, size x size pixels."""
    return our_scene(size, extra=(rt.Sphere(rt.Material(diffuse=RED), **DIFFUSE),))


def whitted_integrator(mi):
    """Register Mitsuba's vectorised Whitted integrator ("whitted", `max_depth` bounces)."""
    import drjit as dr

    class Whitted(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.depth = props.get("max_depth", 4)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            colour = self.trace(scene, mi.Ray3f(ray), mi.Spectrum(1.0), mi.Bool(active), self.depth)
            return colour, mi.Bool(True), []

        def trace(self, scene, ray, weight, active, depth):
            """The Whitted radiance along `ray` times `weight`, for the `active` lanes."""
            ctx = mi.BSDFContext()
            si = scene.ray_intersect(ray, active)
            active = active & si.is_valid()
            bsdf = si.bsdf(ray)
            delta = mi.has_flag(bsdf.flags(), mi.BSDFFlags.Delta)
            lit = active & ~delta
            ds, light = scene.sample_emitter_direction(si, mi.Point2f(0.5), True, lit)
            value = bsdf.eval(ctx, si, si.to_local(ds.d), lit)  # includes the cosine
            colour = dr.select(lit, weight * value * light, 0.0)
            if depth == 0:
                return colour
            bounce = active & delta
            # sample1 = 0 takes a dielectric's reflection (probability F), 1 its refraction
            for choice, lobe in ((0.0, "DeltaReflection"), (1.0, "DeltaTransmission")):
                bs, w = bsdf.sample(ctx, si, mi.Float(choice), mi.Point2f(0.5), bounce)
                take = bounce & mi.has_flag(bs.sampled_type, getattr(mi.BSDFFlags, lobe))
                take &= bs.pdf > 0
                child = si.spawn_ray(si.to_world(bs.wo))
                colour += self.trace(scene, child, weight * w * bs.pdf, take, depth - 1)
            return colour

    mi.register_integrator("whitted", lambda props: Whitted(props))


def mitsuba_scene(mi, size: int, depth: int, spp: int):
    """Scene W in Mitsuba, with the Whitted integrator."""
    scene = mitsuba_dict(mi, size, spp, {"type": "whitted", "max_depth": depth})
    red = {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(RED)}}
    return mi.load_dict({**scene, "red": {"type": "sphere", **DIFFUSE, "bsdf": red}})


def ours(size: int, depth: int, devices):
    """The jitted forward and gradient of scene W, their first-call seconds and the image."""
    scene = scene_w(size)
    shading = lambda s: (*(o.material for o in s.objects), *s.lights)  # nodes of the scene
    params = eqx.filter(shading(scene), eqx.is_inexact_array)
    with_params = lambda p: eqx.tree_at(shading, scene, eqx.combine(p, shading(scene)))
    options = rt.RenderOptions(depth=depth, devices=devices)
    forward = jax.jit(lambda p: rt.render(with_params(p), options))
    image, forward_seconds = seconds(lambda: forward(params))
    target = image * 0.9
    loss = lambda p: jnp.sum((rt.render(with_params(p), options) - target) ** 2)
    gradient = jax.jit(jax.grad(loss))
    grads, gradient_seconds = seconds(lambda: gradient(params))
    finite = all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))
    return (
        lambda: forward(params),
        lambda: gradient(params),
        (forward_seconds, gradient_seconds),
        np.asarray(image),
        finite,
    )


def check(size: int, depth: int) -> None:
    """Print how far our 16-spp image is from Mitsuba's 64-spp one, beside Mitsuba's noise."""
    mi = mitsuba()
    whitted_integrator(mi)
    theirs = [np.asarray(mi.render(mitsuba_scene(mi, size, depth, 64), seed=s)) for s in (1, 2)]
    ours = np.asarray(rt.render(scene_w(size), depth=depth, spp=16))
    print(
        f"scene W, {size}x{size}, depth {depth}: relative RMSE of ours at 16 spp against Mitsuba "
        f"at 64 spp {relative_rmse(ours, theirs[0]):.4f}; Mitsuba at 64 spp, seed 2 against "
        f"seed 1 {relative_rmse(theirs[1], theirs[0]):.4f}; means: ours {ours.mean():.5f}, "
        f"Mitsuba {theirs[0].mean():.5f}"
    )


def main(size: int, depth: int, rounds: int, reference_spp: int, devices: int) -> None:
    if devices > 1:  # before JAX starts its backend
        jax.config.update("jax_num_cpu_devices", devices)
    mi = mitsuba()
    import drjit as dr

    whitted_integrator(mi)
    theirs = mitsuba_scene(mi, size, depth, 1)
    render_theirs = lambda: np.asarray(mi.render(theirs, seed=0))
    their_image, their_first = seconds(render_theirs)
    reference = np.asarray(mi.render(mitsuba_scene(mi, size, depth, reference_spp), seed=1))
    dr.sync_thread()
    sharded = jax.devices() if devices > 1 else None
    forward, gradient, (our_first, gradient_first), our_image, finite = ours(size, depth, sharded)

    rows = []
    for _ in range(rounds):  # alternated, so both see the same load
        rows.append(tuple(median_seconds(fn) for fn in (forward, gradient, render_theirs)))
    f, g, m = (np.array(c) for c in zip(*rows))
    print(
        f"scene W, {size}x{size}, depth {depth}, float32, {jax.devices()[0].device_kind}, "
        f"{rounds} rounds of 3 calls, ours on {devices} device(s)\n"
    )
    print("| program | first call s | median s | per round s |\n|---|---|---|---|")
    for name, first_s, times in (
        ("raytrace_jax forward", our_first, f),
        ("raytrace_jax gradient (materials, light)", gradient_first, g),
        ("Mitsuba 3 Whitted, llvm_ad_rgb, 1 spp", their_first, m),
    ):
        per_round = " / ".join(f"{t:.3f}" for t in times)
        print(f"| {name} | {first_s:.2f} | {np.median(times):.3f} | {per_round} |")
    print(
        f"\nforward / Mitsuba per round: {' / '.join(f'{r:.2f}x' for r in f / m)} "
        f"(median {np.median(f / m):.2f}x)\n"
        f"gradient / forward per round: {' / '.join(f'{r:.2f}x' for r in g / f)} "
        f"(median {np.median(g / f):.2f}x); gradient finite: {finite}\n"
        f"error against Mitsuba at {reference_spp} spp (relative RMSE): ours at 1 spp "
        f"{relative_rmse(our_image, reference):.4f}, Mitsuba at 1 spp "
        f"{relative_rmse(their_image, reference):.4f}"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--depth", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--reference-spp", type=int, default=16)
    parser.add_argument("--devices", type=int, default=1)
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    if args.check:
        check(args.size, args.depth)
    else:
        main(args.size, args.depth, args.rounds, args.reference_spp, args.devices)
