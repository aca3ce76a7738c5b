"""Small scenes and checks shared by the tests."""

import jax
import numpy as np

import raytrace_jax as rt


def look_down_z(width=33, height=33, distance=5.0, **kw) -> rt.Camera:
    return rt.Camera(
        (0.0, 0.0, distance), viewdir=(0.0, 0.0, -1.0), width=width, height=height, **kw
    )


def rmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.sqrt(np.mean((a - b) ** 2)))


def one_ray(scene, origin, direction, depth=5):
    return np.asarray(
        rt.trace_rays(scene, np.asarray([origin]), np.asarray([direction]), depth=depth)
    )[0]


def equations(jaxpr: jax.extend.core.Jaxpr):
    """Every equation of a jaxpr and of its sub-jaxprs (scan, cond, checkpoint, pjit), depth first."""
    for eqn in jaxpr.eqns:
        yield eqn
        for value in eqn.params.values():
            for sub in value if isinstance(value, (list, tuple)) else (value,):
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    sub = sub.jaxpr
                if isinstance(sub, jax.extend.core.Jaxpr):
                    yield from equations(sub)


def jaxpr_scopes(jaxpr: jax.extend.core.Jaxpr) -> set[str]:
    """Every named scope the equations of a jaxpr (and its sub-jaxprs) were traced in."""
    return {name for eqn in equations(jaxpr) for name in str(eqn.source_info.name_stack).split("/")}
