"""Mesh files (OBJ, PLY, STL, OFF, glTF/GLB) through trimesh, as `TriangleMesh`es."""

from pathlib import Path

import numpy as np
import trimesh

from .._materials import Material
from ..geometry import TriangleMesh
from ._tokens import SceneError


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-vertex normals (V, 3): the normalised mean of the unit normals of adjacent faces (SBT
    `gennormals`); a vertex of degenerate faces only gets a zero normal."""
    v = points[faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    total = np.zeros_like(points, dtype=float)
    for k in range(3):
        np.add.at(total, faces[:, k], n)
    length = np.linalg.norm(total, axis=1, keepdims=True)
    return np.divide(total, length, out=np.zeros_like(total), where=length > 0)


def load_mesh(
    path: str | Path, *, material: Material | None = None, transform=None
) -> TriangleMesh:
    """Load a mesh file as one triangulated `TriangleMesh` (a glTF scene is flattened with its node
    transforms). Vertex normals come from the file when it has them, else trimesh computes them."""
    path = Path(path)
    if not path.exists():
        raise SceneError(f"{path}:1:1: mesh file not found")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many exception types for bad files
        raise SceneError(f"{path}:1:1: cannot read the mesh ({type(e).__name__}: {e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SceneError(f"{path}:1:1: the file holds no triangles")
    vertices = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces, dtype=np.int32)
    if not np.all(np.isfinite(vertices)):
        raise SceneError(f"{path}:1:1: the mesh has non-finite vertex coordinates")
    normals = np.asarray(mesh.vertex_normals, dtype=float)
    return TriangleMesh(vertices, faces, normals, material, transform)
