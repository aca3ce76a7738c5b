"""The showcase scene (shipped in the package as `rt.showcase_scene`): a diffuse ground, a mirror
sphere, a glass sphere and a diffuse sphere under two lights. `python examples/showcase.py out.png`
renders it (also `raytrace-jax demo`)."""

import sys

import raytrace_jax as rt
from raytrace_jax import showcase_scene

__all__ = ["showcase_scene"]

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "showcase.png"
    rt.write_image(out, rt.render(showcase_scene(), depth=5))
    print(out)
