"""The showcase scene: a diffuse ground, a mirror sphere, a glass sphere and a diffuse sphere under
two lights (`raytrace-jax demo`; the same scene as `examples/scenes/showcase.ray`)."""

import math

from ._camera import Camera
from ._lights import DirectionalLight, PointLight
from ._materials import Material
from ._scene import Scene
from .geometry import Sphere, Square, rotate, scale, translate


def showcase_scene(width: int = 512, height: int = 512) -> Scene:
    """The showcase at `width` x `height` pixels."""
    ground = Square(
        Material(diffuse=(0.55, 0.5, 0.45), ambient=(0.55, 0.5, 0.45), specular=0.05, shininess=8),
        translate(0, -1, 0) @ rotate((1, 0, 0), -math.pi / 2) @ scale(24),
    )
    back = Square(
        Material(diffuse=(0.25, 0.35, 0.55), ambient=(0.25, 0.35, 0.55)),
        translate(0, 5, -8) @ scale(24, 12, 1),
    )
    mirror = Sphere(
        Material(diffuse=0.05, specular=0.8, shininess=200, reflective=0.85),
        center=(-1.6, 0.0, -1.5),
        radius=1.0,
    )
    glass = Sphere(
        Material(
            diffuse=0.0, specular=0.9, shininess=300, reflective=0.08, transmissive=0.9, index=1.5
        ),
        center=(0.55, -0.2, 0.4),
        radius=0.8,
    )
    diffuse = Sphere(
        Material(diffuse=(0.8, 0.2, 0.15), ambient=(0.8, 0.2, 0.15), specular=0.3, shininess=40),
        center=(1.9, -0.35, -1.6),
        radius=0.65,
    )
    lights = (
        PointLight((4.0, 6.0, 5.0), (0.9, 0.85, 0.8), constant=1.0, linear=0.0, quadratic=0.005),
        DirectionalLight((0.5, -1.0, -0.6), (0.35, 0.38, 0.45)),
    )
    camera = Camera((0.0, 1.3, 6.0), look_at=(0.0, -0.2, -0.5), fov=45, width=width, height=height)
    return Scene(camera, (ground, back, mirror, glass, diffuse), lights, ambient=0.08)
