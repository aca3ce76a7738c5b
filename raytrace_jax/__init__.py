"""raytrace_jax: a differentiable, jit-compiled Whitted ray tracer in pure JAX."""

from importlib import metadata as _metadata

from . import _xla_flags  # noqa: F401  (first: selects XLA:CPU's fast emitters; see the module)
from ._batch import render_batch as render_batch
from ._camera import Camera as Camera
from ._conventions import LECTURE as LECTURE
from ._conventions import UT2026 as UT2026
from ._conventions import Conventions as Conventions
from ._dispersion import Cauchy as Cauchy
from ._edges import EdgeGradients as EdgeGradients
from ._fit import FitResult as FitResult
from ._fit import FitStep as FitStep
from ._fit import fit as fit
from ._gradcheck import GradientCheck as GradientCheck
from ._gradcheck import check_gradients as check_gradients
from ._lights import AbstractLight as AbstractLight
from ._lights import DirectionalLight as DirectionalLight
from ._lights import DiscLight as DiscLight
from ._lights import PointLight as PointLight
from ._lights import RectLight as RectLight
from ._lights import SphereLight as SphereLight
from ._lights import SpotLight as SpotLight
from ._materials import Material as Material
from ._options import RenderOptions as RenderOptions
from ._scene import Scene as Scene
from ._showcase import showcase_scene as showcase_scene
from ._sizing import DenseTreeWarning as DenseTreeWarning
from ._textures import Texture as Texture
from ._tracer import Paths as Paths
from ._tracer import render as render
from ._tracer import replay as replay
from ._tracer import search as search
from ._tracer import trace_rays as trace_rays
from .geometry import AbstractShape as AbstractShape
from .geometry import Box as Box
from .geometry import Cone as Cone
from .geometry import Cylinder as Cylinder
from .geometry import Sphere as Sphere
from .geometry import Square as Square
from .geometry import TriangleMesh as TriangleMesh
from .geometry import rotate as rotate
from .geometry import scale as scale
from .geometry import translate as translate
from .io import Compat as Compat
from .io import SceneError as SceneError
from .io import load_mesh as load_mesh
from .io import load_scene as load_scene
from .io import parse_scene as parse_scene
from .io import read_image as read_image
from .io import write_image as write_image

try:
    __version__ = _metadata.version("raytrace_jax")
except _metadata.PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
