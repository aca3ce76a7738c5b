"""The world outside the trace: scene files, mesh files and images (host-side NumPy, never traced)."""

from .._image_files import read_image as read_image
from .._image_files import write_image as write_image
from ._meshes import load_mesh as load_mesh
from ._rayfile import PRESETS as PRESETS
from ._rayfile import Compat as Compat
from ._rayfile import load_scene as load_scene
from ._rayfile import parse_scene as parse_scene
from ._tokens import SceneError as SceneError
