"""Per-vertex materials of meshes (the SBT `materials` list): blended at the hit."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import one_ray

import raytrace_jax as rt

CORNERS = np.array([[-1.0, -1.0, 0.0], [2.0, -1.0, 0.0], [-1.0, 2.0, 0.0]])


def _triangle(vertex_materials, lights=(), extra=()):
    mesh = rt.TriangleMesh(CORNERS, [[0, 1, 2]], vertex_materials=vertex_materials)
    cam = rt.Camera((0, 0, 5), look_at=(0, 0, 0), width=4, height=4)
    return rt.Scene(cam, (mesh, *extra), lights)


def test_emission_is_the_barycentric_blend(x64):
    emissive = jnp.eye(3)  # red, green and blue corners
    vertex = rt.Material.stack([rt.Material(emissive=e) for e in emissive])
    # the point 0.2 v0 + 0.3 v1 + 0.5 v2, hit straight down the z axis
    point = np.array([0.2, 0.3, 0.5]) @ CORNERS
    colour = one_ray(_triangle(vertex), point + (0, 0, 3), (0, 0, -1), depth=0)
    np.testing.assert_allclose(colour, [0.2, 0.3, 0.5], rtol=1e-12)

    def red(e):
        scene = _triangle(rt.Material.stack([rt.Material(emissive=x) for x in e]))
        origin = jnp.asarray(point + (0, 0, 3))
        return rt.trace_rays(scene, origin[None], jnp.array([[0.0, 0.0, -1.0]]), depth=0)[0, 0]

    np.testing.assert_allclose(jax.grad(red)(emissive)[:, 0], [0.2, 0.3, 0.5], rtol=1e-12)


def test_shadow_takes_the_transmission_at_the_crossing(x64):
    # a floor at z = -1 lit from +z through the triangle, whose corners let through 1, 0, 0.5
    vertex = rt.Material.stack([rt.Material(transmissive=k) for k in (1.0, 0.0, 0.5)])
    floor = rt.Box(rt.Material(diffuse=1.0), center=(0, 0, -1.5), size=(10, 10, 1))
    scene = _triangle(vertex, (rt.DirectionalLight((0, 0, -1), 1.0),), (floor,))
    b = np.array([0.25, 0.25, 0.5])
    point = b @ CORNERS + (0, 0, -1)
    colour = one_ray(scene, point + (0, 0, 0.5), (0, 0, -1), depth=0)
    np.testing.assert_allclose(colour, b @ [1.0, 0.0, 0.5], rtol=1e-12)


def _recorded_crossings(scene):
    record = rt.search(scene, depth=1).record
    return [level.crossed for level in (*record.head, record.body) if level is not None]


def test_the_search_records_the_triangle_crossed_only_where_corners_blend():
    """The replay blends a mesh's corners' k_t at the triangle a shadow ray crosses, so the
    search records that triangle (int32, -1: none); for every other see-through object it
    records only whether it is crossed (bool, a quarter of the bytes)."""
    light = (rt.DirectionalLight((0, 0, -1), 1.0),)
    floor = rt.Box(rt.Material(diffuse=1.0), center=(0, 0, -1.5), size=(10, 10, 1))
    vertex = rt.Material.stack([rt.Material(transmissive=k) for k in (1.0, 0.0, 0.5)])
    blended = _recorded_crossings(_triangle(vertex, light, (floor,)))
    glass = rt.Sphere(rt.Material(transmissive=0.5), center=(0, 0, -0.5), radius=0.3)
    uniform = rt.TriangleMesh(CORNERS, [[0, 1, 2]], material=rt.Material(transmissive=0.5))
    cam = rt.Camera((0, 0, 5), look_at=(0, 0, 0), width=4, height=4)
    plain = _recorded_crossings(rt.Scene(cam, (uniform, glass, floor), light))
    # corners that blend, but let no light through: the mesh is opaque, only the sphere crossed
    opaque = rt.Material.stack([rt.Material(diffuse=k) for k in (1.0, 0.0, 0.5)])
    mixed = _recorded_crossings(_triangle(opaque, light, (glass, floor)))
    assert blended and all(c.dtype == jnp.int32 and int(c.min()) == -1 for c in blended)
    assert plain and all(c.dtype == bool and c.shape[-1] == 2 for c in plain)
    assert mixed and all(c.dtype == bool and c.shape[-1] == 1 for c in mixed)


# the UT 2026 shadows compile the largest programs (>= 20 s on 2 cores): a slow variant
@pytest.mark.parametrize(
    "lighting",  # lit and walked are the slow variants (13-16 s each on 2 cores)
    [
        "dark",
        pytest.param("lit", marks=pytest.mark.slow),
        pytest.param("walked", marks=pytest.mark.slow),
    ],
)
def test_see_through_corners_render_without_lights_and_with_walked_shadows(lighting):
    """A mesh whose corners blend k_t, rendered through the buffer where the search records no
    crossings: with no light, and with the UT 2026 shadows (walked in the replay)."""
    vertex = rt.Material.stack([rt.Material(transmissive=k, diffuse=0.5) for k in (1, 0, 0.5)])
    floor = rt.Box(rt.Material(diffuse=1.0, ambient=0.5), center=(0, 0, -1.5), size=(10, 10, 1))
    lights = () if lighting == "dark" else (rt.PointLight((0, 0, 4), 1.0),)
    scene = _triangle(vertex, lights, (floor,))
    if lighting == "walked":
        scene = rt.Scene(scene.camera, scene.objects, scene.lights, conventions=rt.UT2026)
    buffered = rt.render(scene, depth=2, capacity=1.0)
    # two programs, which XLA fuses differently: float32 rounding apart
    dense = rt.render(scene, depth=2, capacity=math.inf)
    np.testing.assert_allclose(buffered, dense, rtol=1e-6, atol=1e-7)
    assert np.all(np.isfinite(np.asarray(buffered)))


def test_loader_keeps_one_mesh_with_vertex_materials():
    scene = rt.parse_scene(
        """SBT-raytracer 1.0
        camera { position = (0, 0, 5); viewdir = (0, 0, -1); updir = (0, 1, 0); }
        polymesh {
          points = ((-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0));
          faces = ((0, 1, 2, 3));
          materials = ({ emissive = (1, 0, 0); }, { emissive = (0, 1, 0); },
                       { emissive = (0, 0, 1); }, { emissive = (1, 1, 1); });
        }"""
    )
    (mesh,) = scene.objects
    assert mesh.faces.shape == (2, 3) and mesh.vertex_materials.emissive.shape == (4, 3)
    np.testing.assert_allclose(mesh.material.emissive, [0.5, 0.5, 0.5])
    centre = one_ray(scene, (0.0, 0.0, 3.0), (0.0, 0.0, -1.0), depth=0)
    # the middle of the fan diagonal from vertex 0 to vertex 2: half red, half blue
    np.testing.assert_allclose(centre, [0.5, 0.0, 0.5], atol=1e-6)
