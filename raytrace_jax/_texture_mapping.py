"""Texture maps at render time: each mapped material field as the tracer applies it, the uv of a
hit (the kind's `uv` function, or a mesh's corner uv blended at the hit) and the field's value
there in place of the material's constant."""

import equinox as eqx
import jax
import jax.numpy as jnp

from ._custom_types import Array
from ._math import transform_point
from ._textures import Texture, textured_fields
from .geometry._mesh import blend_corners


class MappedField(eqx.Module):
    """One mapped material field of one object, as the tracer applies it: the texture, the
    object's world-to-object transform (None where hits blend corner uv) and kernel parameters."""

    texture: Texture
    world_to_object: Array | None
    params: tuple
    object_id: int = eqx.field(static=True)
    field: str = eqx.field(static=True)
    uv: object = eqx.field(static=True)  # the kind's `uv(params, p) -> (2,)`; None: corner uv


def mapped_fields(objects: tuple) -> tuple[MappedField, ...]:
    """The `MappedField` of every (object, field) of `textured_fields`."""
    out = []
    for i, field in textured_fields(objects):
        o = objects[i]
        texture = getattr(o.material, field)
        if o.blends_corners:
            out.append(MappedField(texture, None, (), i, field, None))
        elif type(o).uv is None:
            raise ValueError(f"Scene.objects[{i}]: a {type(o).__name__} has no uv to map {field}")
        else:
            w2o = jnp.linalg.inv(o.transform)
            out.append(MappedField(texture, w2o, o.params(), i, field, type(o).uv))
    return tuple(out)


def mesh_corner_uv(objects: tuple) -> Array | None:
    """The uv (triangles, 3, 2) of every mesh triangle's corners, in the mesh group's order
    (0 for meshes without uv); None when no mesh is mapped."""
    if not any(objects[i].blends_corners for i, _ in textured_fields(objects)):
        return None
    return jnp.concatenate([o.corner_uv() for o in objects if o.blends_corners])


def apply_textures(fields, materials, hit, p: Array, corner_uv: Array | None, rgb: tuple):
    """`materials` (per ray) with each mapped field's texture value where a ray hit its object;
    p (n, 3) the world hit points; `rgb` the names of the RGB fields. The uv of an object is
    computed once, however many of its fields are mapped."""
    uv_of = {}
    for f in fields:
        with jax.named_scope("texture"):
            if f.object_id not in uv_of:
                if f.uv is None:  # the corners' uv, blended at the hit
                    uv_of[f.object_id] = blend_corners(hit.bary, corner_uv[hit.triangle])
                else:
                    local = transform_point(f.world_to_object, p)
                    uv_of[f.object_id] = jax.vmap(lambda q, f=f: f.uv(f.params, q))(local)
            value = f.texture.value(uv_of[f.object_id], f.field in rgb)
            on = hit.object_id == f.object_id
            old = getattr(materials, f.field)
            new = jnp.where(on.reshape(-1, *[1] * (old.ndim - 1)), value, old)
            materials = materials._replace(**{f.field: new})
    return materials
