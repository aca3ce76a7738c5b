"""Primitives in their SBT object spaces, placed by affine transforms."""

from ._box import Box as Box
from ._cone import Cone as Cone
from ._cone import Cylinder as Cylinder
from ._mesh import TriangleMesh as TriangleMesh
from ._shape import AbstractShape as AbstractShape
from ._sphere import Sphere as Sphere
from ._square import Square as Square
from ._transform import rotate as rotate
from ._transform import scale as scale
from ._transform import translate as translate
