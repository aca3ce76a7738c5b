"""raytrace_jax: a differentiable, jit-compiled Whitted ray tracer in pure JAX."""

from ._camera import Camera as Camera
from ._conventions import LECTURE as LECTURE, UT2026 as UT2026, Conventions as Conventions
from ._lights import DirectionalLight as DirectionalLight, PointLight as PointLight
from ._materials import Material as Material
from ._scene import Features as Features, Scene as Scene
from ._tracer import render as render, trace_rays as trace_rays
from .geometry import (
    Box as Box,
    Cone as Cone,
    Cylinder as Cylinder,
    Sphere as Sphere,
    Square as Square,
    TriangleMesh as TriangleMesh,
    rotate as rotate,
    scale as scale,
    translate as translate,
)
from .io import read_image as read_image, write_image as write_image

__version__ = "0.1.0"
