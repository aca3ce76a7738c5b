"""Exact Fresnel against Mitsuba 3, on a scene where the two models must agree.

    python benchmarks/fresnel_vs_mitsuba.py [--size 64] [--spp 1024] [--out benchmarks/out]

A diffuse ground, a glass sphere (`reflective = transmissive = 1`, index 1.5, `fresnel=True`), a
mirror sphere, one point light, a black background. Our Whitted tracer follows every reflected
and refracted branch, weighted by F and (1 - F) (eta_i / eta_t)^2, and shades the first diffuse
hit with the point light; Mitsuba's own dielectric and conductor BSDFs, sampled by a path that
chooses reflection or refraction with probability F and stops at the first diffuse hit with
next-event estimation (a full `path` integrator would add diffuse interreflection, which a
Whitted model has not). Shadow rays are blocked by the glass in both (`shadows="opaque"`).

Conventions that make the two equal (docs/extensions.md): Mitsuba's diffuse BSDF is rho / pi,
our k_d is rho, so our point light's colour is Mitsuba's intensity / pi, with quadratic
attenuation 1 / d^2; Mitsuba's rectangles span [-1, 1]^2, ours [-0.5, 0.5]^2.

Needs the `bench` extra (Mitsuba 3); runs Mitsuba's `scalar_rgb` variant, the integrator in
Python once per sample (182 s for Mitsuba at 64x64, 1024 spp x 2, on 2 cores; ours 20 s).
"""

import argparse
import math
import time
from pathlib import Path

import numpy as np
from vs_mitsuba import sensor

import raytrace_jax as rt

LIGHT = (2.0, 4.0, 3.0)
INTENSITY = 20.0  # Mitsuba's point-light intensity; ours is INTENSITY / pi
GROUND = 0.7
EYE, TARGET, FOV = (0.0, 1.2, 5.0), (0.0, -0.3, 0.0), 40.0
GLASS = dict(center=(0.55, -0.2, 0.2), radius=0.8)
MIRROR = dict(center=(-1.1, -0.3, -1.2), radius=0.7)


def our_scene(size: int, fresnel: bool = True, extra: tuple = ()) -> rt.Scene:
    """The scene in raytrace_jax, with the objects `extra` added."""
    glass = rt.Material(reflective=1.0, transmissive=1.0, index=1.5, fresnel=fresnel)
    objects = (
        rt.Square(
            rt.Material(diffuse=GROUND),
            rt.translate(0, -1, 0) @ rt.rotate((1, 0, 0), -math.pi / 2) @ rt.scale(8.0),
        ),
        rt.Sphere(glass, **GLASS),
        rt.Sphere(rt.Material(reflective=1.0), **MIRROR),
        *extra,
    )
    light = rt.PointLight(LIGHT, INTENSITY / math.pi, constant=0, linear=0, quadratic=1)
    camera = rt.Camera(EYE, look_at=TARGET, fov=FOV, width=size, height=size)
    return rt.Scene(camera, objects, (light,), conventions=rt.Conventions(shadows="opaque"))


def mitsuba():
    """Mitsuba 3 (`scalar_rgb`: its vectorised CPU variant needs a libLLVM >= 17, absent here)
    with the reference integrator registered."""
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    mi.set_log_level(mi.LogLevel.Error)  # the scalar variant warns that Python is slow

    class SpecularThenDirect(mi.SamplingIntegrator):
        """One path at a time: follow delta BSDFs (sampled: reflection or refraction chosen with
        probability F at a dielectric), then next-event estimation at the first non-delta hit,
        and stop: the Whitted model's expectation."""

        def __init__(self, props):
            super().__init__(props)
            self.max_depth = props.get("max_depth", 8)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            ray, throughput, ctx = mi.Ray3f(ray), mi.Spectrum(1.0), mi.BSDFContext()
            for _ in range(self.max_depth + 1):
                si = scene.ray_intersect(ray)
                if not si.is_valid():
                    break
                bsdf = si.bsdf(ray)
                if not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Delta):
                    ds, light = scene.sample_emitter_direction(si, sampler.next_2d(), True)
                    value = bsdf.eval(ctx, si, si.to_local(ds.d))  # includes the cosine
                    return throughput * value * light, True, []
                bs, weight = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d())
                throughput *= weight
                ray = si.spawn_ray(si.to_world(bs.wo))
            return mi.Spectrum(0.0), True, []

    mi.register_integrator("specular_then_direct", lambda props: SpecularThenDirect(props))
    return mi


def mitsuba_dict(mi, size: int, spp: int, integrator: dict) -> dict:
    """The scene as Mitsuba's `load_dict` takes it, rendered by `integrator`."""
    T = mi.ScalarTransform4f
    rgb = lambda v: {"type": "rgb", "value": [v, v, v]}
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": sensor(mi, size, EYE, TARGET, FOV, spp),
        "ground": {
            "type": "rectangle",
            "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(4.0),
            "bsdf": {"type": "diffuse", "reflectance": rgb(GROUND)},
        },
        "glass": {
            "type": "sphere",
            "center": list(GLASS["center"]),
            "radius": GLASS["radius"],
            "bsdf": {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0},
        },
        "mirror": {
            "type": "sphere",
            "center": list(MIRROR["center"]),
            "radius": MIRROR["radius"],
            "bsdf": {"type": "conductor", "material": "none"},
        },
        "light": {"type": "point", "position": list(LIGHT), "intensity": rgb(INTENSITY)},
    }


def mitsuba_image(mi, size: int, spp: int, seed: int, depth: int = 8) -> np.ndarray:
    integrator = {"type": "specular_then_direct", "max_depth": depth}
    scene = mi.load_dict(mitsuba_dict(mi, size, spp, integrator))
    return np.asarray(mi.render(scene, seed=seed), np.float64)


def compare(size: int, spp: int, our_spp: int = 64, depth: int = 8) -> dict:
    """Ours (float32, `our_spp`) against the mean of two Mitsuba renders of `spp` each: the
    RMSE between them, Mitsuba's own noise (RMS standard error of the mean image, from the
    two renders' difference) and their ratio; also the same for ours without Fresnel."""
    mi = mitsuba()
    t0 = time.perf_counter()
    a, b = (mitsuba_image(mi, size, spp, seed, depth) for seed in (1, 2))
    mitsuba_seconds = time.perf_counter() - t0
    reference = 0.5 * (a + b)
    noise = float(np.sqrt(np.mean((a - b) ** 2)) / 2)  # std of the mean of two
    out = {"size": size, "spp": spp, "mitsuba_noise": noise, "mitsuba_seconds": mitsuba_seconds}
    for fresnel in (True, False):
        t0 = time.perf_counter()
        ours = np.asarray(rt.render(our_scene(size, fresnel), depth=depth, spp=our_spp))
        key = "fresnel" if fresnel else "constant_weights"
        rmse = float(np.sqrt(np.mean((ours - reference) ** 2)))
        out[key] = {
            "rmse": rmse,
            "ratio_to_noise": rmse / noise,
            "mean_difference": float(np.mean(ours - reference)),
            "seconds": time.perf_counter() - t0,
        }
        out[key + "_image"] = ours
    out["reference_image"] = reference
    return out


def picture(result: dict) -> np.ndarray:
    """Ours with Fresnel | Mitsuba | 10 x |difference| | ours with constant weights."""
    ours, theirs = result["fresnel_image"], result["reference_image"]
    difference = np.clip(10 * np.abs(ours - theirs), 0, 1)
    return np.concatenate([ours, theirs, difference, result["constant_weights_image"]], axis=1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--spp", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out"))
    args = parser.parse_args()
    result = compare(args.size, args.spp)
    print(
        f"Mitsuba 3 ({args.spp} spp x 2 seeds, {result['mitsuba_seconds']:.1f} s): "
        f"noise (RMS std error of the mean) {result['mitsuba_noise']:.2e}"
    )
    for key in ("fresnel", "constant_weights"):
        r = result[key]
        print(
            f"ours, {key:16s}: RMSE {r['rmse']:.2e} = {r['ratio_to_noise']:.2f} x noise, "
            f"mean difference {r['mean_difference']:+.2e}, {r['seconds']:.1f} s"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    rt.write_image(args.out / "fresnel_vs_mitsuba.png", picture(result))
    np.savez(
        args.out / "fresnel_vs_mitsuba.npz",
        **{k: v for k, v in result.items() if k.endswith("image")},
    )


if __name__ == "__main__":
    main()
