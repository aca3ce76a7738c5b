"""The camera's frame in the edge-aware mode: a pixel integral's derivative by the divergence theorem.

A pinhole camera whose eye stays put sees the same radiance along every direction when its frame
(fov, aspect, view and up directions) changes: only where each direction lands on the image plane
moves. Let w(x, theta) be the point of the reference camera's image plane (theta_0) that the
camera at theta sees through its image point x, so that the image is f(x, theta) = f_0(w(x, theta)),
and W = dw/dtheta. Then, for a pixel P (Gauss's divergence theorem, in the distributional sense, so
that f_0 may jump),

    d/dtheta int_P f dx = int_P grad f_0 . W dx = oint_dP f_0 (W . n) ds - int_P f_0 (div W) dx.

Both terms read the values of f_0, never its derivative: every edge inside the pixel counts, seen
directly or through mirrors and glass, and so does the image compressed by a refracting rim, whose
per-sample derivative grows without bound (docs/edges.md). With p = `EdgeGradients.warp`, the
side integrals are midpoint sums of p^2 samples per pixel side, and the area integral is the mean
of p^2 samples in the pixel (the rotated arrangement: an edge near the axes is resolved to 1/p^2
px, as on the sides) times div W at its centre (constant over the image for the fov, smooth for
a turn). The eye's own motion is not
a warp (parallax): its derivative stays with plain AD and the edges, which see the frame fixed.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ._camera import Camera, sample_offsets
from ._custom_types import Array
from ._edges import camera_rays, colours_held, dense_branches
from ._level import world_of
from ._math import cross, dot, safe_div

# Rays per call of the tracer (`lax.map` over chunks): CHUNK / B^depth samples, B^depth rays each
CHUNK = 1 << 16


def frame_fixed(camera: Camera) -> Camera:
    """The same camera with its frame taken without gradient and its eye live: the part of its
    derivative that `warp_term` does not give."""
    fixed = jax.lax.stop_gradient
    return Camera(
        camera.position,
        viewdir=fixed(camera.forward()),
        updir=fixed(camera.updir),
        fov=None if camera.fov is None else fixed(camera.fov),
        aspect=None if camera.aspect is None else fixed(camera.aspect),
        width=camera.width,
        height=camera.height,
        sampling=camera.sampling,
        basis=camera.basis,
    )


def image_point(reference: Camera, camera: Camera, xy: Array) -> Array:
    """w: where the ray of `camera` through image points xy (n, 2) meets the image plane of
    `reference`, in its pixel units (n, 2) (x right, y up, as `camera_rays` takes them)."""
    look, u, v = reference.frame()
    d = camera_rays(camera, xy)[1]
    n = cross(u, v)
    p = safe_div(dot(look, n), dot(d, n))[:, None] * d - look  # on the plane: p = a u + b v
    a = dot(p, cross(v, n)) / dot(u, cross(v, n))  # the dual basis of (u, v) in the plane
    b = dot(p, cross(n, u)) / dot(v, cross(n, u))
    return jnp.stack([(a + 0.5) * reference.width, (b + 0.5) * reference.height], axis=-1)


def _sides(width: int, height: int, points: int):
    """Midpoints of `points` equal pieces of every pixel side: their image points (n, 2), the
    axis of the side's normal (n,: 0 for +x, 1 for +y), the pixel that normal points out of and
    the one it points into (n,; H W where there is none, at the image's border)."""
    k = (np.arange(points) + 0.5) / points
    pixel = lambda col, row_up: np.where(
        (col >= 0) & (col < width) & (row_up >= 0) & (row_up < height),
        (height - 1 - row_up) * width + col,
        width * height,
    )
    i, j, s = np.meshgrid(np.arange(width + 1), np.arange(height), k, indexing="ij")
    upright = (np.stack([i, j + s], -1).reshape(-1, 2), pixel(i - 1, j), pixel(i, j))
    i, j, s = np.meshgrid(np.arange(width), np.arange(height + 1), k, indexing="ij")
    level = (np.stack([i + s, j], -1).reshape(-1, 2), pixel(i, j - 1), pixel(i, j))
    xy = np.concatenate([upright[0], level[0]])
    axis = np.repeat([0, 1], [upright[0].shape[0], level[0].shape[0]])
    out = np.concatenate([upright[1].ravel(), level[1].ravel()])
    into = np.concatenate([upright[2].ravel(), level[2].ravel()])
    return xy, axis, out, into


def _area_samples(width: int, height: int, points: int) -> np.ndarray:
    """points^2 samples per pixel in the rotated arrangement (`sample_offsets`): their image
    points (height width points^2, 2), pixel by pixel, row 0 at the top."""
    offsets = sample_offsets(points * points, "rotated")
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    corner = np.stack([cols, height - 1 - rows], -1).reshape(-1, 1, 2)
    return (corner + offsets).reshape(-1, 2)


def _colours_of(world, camera, xy: Array, depth: int) -> Array:
    """The colours (n, 3) of image points xy (n, 2), in chunks of at most CHUNK rays, each
    through a buffer of B^depth rays a point: the dense tree's deepest level, none dropped."""
    dense = dense_branches(world) ** depth
    chunk = max(256, CHUNK // dense)
    n = xy.shape[0]
    padded = jnp.concatenate([xy, jnp.broadcast_to(xy[-1], (-n % chunk, 2))])
    f = jax.lax.map(
        lambda p: colours_held(world, camera, p, depth, float(dense))[0],
        padded.reshape(-1, chunk, 2),
    )
    return f.reshape(-1, 3)[:n]


def warp_term(scene, options, points: int) -> Array:
    """The frame's term (height, width, 3): value 0, derivative the pixel integrals' in the
    camera's frame (the module docstring), from points^2 samples on each pixel side and
    points^2 inside each pixel."""
    cam, ref = scene.camera, jax.lax.stop_gradient(scene.camera)
    W, H, m = cam.width, cam.height, points * points
    fixed = jax.lax.stop_gradient(scene)
    world = world_of(fixed, options.features, options.threshold, options.accelerate)
    xy, axis, out, into = _sides(W, H, m)
    n = xy.shape[0]
    xy = jnp.asarray(np.concatenate([xy, _area_samples(W, H, points)]), world.eps.dtype)
    f = jax.lax.stop_gradient(_colours_of(world, ref, xy, options.depth))
    area = f[n:].reshape(H * W, m, 3).mean(axis=1)  # int_P f_0 dx
    w = image_point(ref, cam, xy[:n])
    flux = jnp.take_along_axis(w - jax.lax.stop_gradient(w), jnp.asarray(axis)[:, None], 1)
    side = f[:n] * flux / m  # oint_dP f_0 (W . n) ds, piece by piece
    term = jnp.zeros((H * W + 1, 3), f.dtype).at[out].add(side).at[into].add(-side)[:-1]
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    centres = jnp.asarray(np.stack([cols + 0.5, H - 0.5 - rows], -1).reshape(-1, 2), f.dtype)
    divergence = jax.vmap(
        lambda x: jnp.trace(jax.jacfwd(lambda x: image_point(ref, cam, x[None])[0])(x))
    )(centres)
    term = term - area * (divergence - jax.lax.stop_gradient(divergence))[:, None]
    return term.reshape(H, W, 3)
