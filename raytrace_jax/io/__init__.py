"""Reading and writing the world outside the trace: images (and, later, scene and mesh files)."""

from ._image import read_image as read_image
from ._image import write_image as write_image
