"""Rendering conventions: where SBT ray tracers and the lecture notes differ, one switch per
difference. A `Scene` carries its conventions as static structure, so a loaded file renders as
its own tracer would."""

import dataclasses
from typing import Literal


@dataclasses.dataclass(frozen=True)
class Conventions:
    """**Attributes:**

    - `diffuse`: `"one_sided"` uses max(0, N.L) (lecture); `"two_sided"` uses |N.L| (UT 2026).
    - `specular`: `"phong"` uses (R.V)^n; `"blinn"` uses (N.H)^n.
    - `transmission`: `"surface"` weights a refracted ray by k_t at the surface (lecture);
      `"absorb"` weights what a ray sees inside an object by k_t^length (UT 2026), for rays and
      shadow rays (these walked from hit to hit as the reference does; see `transmittance`).
    - `shadows`: `"transmissive"` multiplies the occluders' k_t; `"opaque"` gives 0 on any hit.
    - `radiance_scaling`: a `Material(fresnel=True)` scales the radiance a refracted ray brings
      back by (eta_i / eta_t)^2 (radiance is n^2-compressed across an interface, as pbrt and
      Mitsuba transport it); False leaves it unscaled. No effect on other materials.
    - `ray_epsilon`: self-intersection offset and minimum hit distance in world units; `None`
      scales it with the scene (1e-5 of the scene's extent).
    """

    diffuse: Literal["one_sided", "two_sided"] = "one_sided"
    specular: Literal["phong", "blinn"] = "phong"
    transmission: Literal["surface", "absorb"] = "surface"
    shadows: Literal["transmissive", "opaque"] = "transmissive"
    radiance_scaling: bool = True
    ray_epsilon: float | None = None

    def __post_init__(self):
        choices = {
            "diffuse": ("one_sided", "two_sided"),
            "specular": ("phong", "blinn"),
            "transmission": ("surface", "absorb"),
            "shadows": ("transmissive", "opaque"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"Conventions.{name} must be one of {allowed}, got {getattr(self, name)!r}"
                )
        if not isinstance(self.radiance_scaling, bool):
            raise ValueError(
                f"Conventions.radiance_scaling must be True or False, got {self.radiance_scaling!r}"
            )
        if self.ray_epsilon is not None and not self.ray_epsilon > 0:
            raise ValueError(f"Conventions.ray_epsilon must be > 0, got {self.ray_epsilon}")


LECTURE = Conventions()
UT2026 = Conventions(diffuse="two_sided", transmission="absorb", ray_epsilon=1e-8)
