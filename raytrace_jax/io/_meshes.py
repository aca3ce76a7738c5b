"""Mesh files (OBJ, PLY, STL, OFF, glTF/GLB) through trimesh, as `TriangleMesh`es."""

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._materials import Material
from ..geometry import TriangleMesh
from ._tokens import SceneError

if TYPE_CHECKING:  # imported where it is used: with SciPy, about a fifth of a second
    import trimesh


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


def _file_normals(mesh: "trimesh.Trimesh") -> np.ndarray | None:
    """The vertex normals the file gave (trimesh keeps them in its cache until the mesh changes),
    or None when it gave none."""
    cache = getattr(getattr(mesh, "_cache", None), "cache", {})
    normals = cache.get("vertex_normals")
    if normals is None or np.shape(normals) != np.shape(mesh.vertices):
        return None
    return np.asarray(normals, dtype=float)


def _read(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vertices, triangles and the file's vertex normals (None unless every part has them) of a
    mesh file; a scene (glTF) is flattened with its node transforms."""
    import trimesh

    loaded = trimesh.load(path, process=False)
    parts = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    parts = [m for m in parts if isinstance(m, trimesh.Trimesh) and len(m.faces)]
    if not parts:
        raise SceneError(f"{path}:1:1: the file holds no triangles")
    normals = [_file_normals(m) for m in parts]
    offsets = np.cumsum([0] + [len(m.vertices) for m in parts])
    vertices = np.concatenate([np.asarray(m.vertices, dtype=float) for m in parts])
    faces = np.concatenate([np.asarray(m.faces) + o for m, o in zip(parts, offsets)])
    given = None if any(n is None for n in normals) else np.concatenate(normals)
    return vertices, faces.astype(np.int32), given


def load_mesh(
    path: str | Path,
    *,
    material: Material | None = None,
    transform=None,
    smooth: bool | float | None = None,
) -> TriangleMesh:
    """Load a mesh file as one triangulated `TriangleMesh` (a glTF scene is flattened with its
    node transforms).

    `smooth` chooses the shading normals: None (default) takes the file's vertex normals when it
    has them and is flat otherwise (each triangle its own normal, so a box stays a box); True
    smooths across every edge (SBT `gennormals`: the mean of the adjacent faces' normals); a
    float is a crease angle in radians, smooth across edges whose faces meet at a smaller angle
    and sharp across the others (trimesh's `smooth_shade`); False is flat even where the file
    has normals.
    """
    path = Path(path)
    if not path.exists():
        raise SceneError(f"{path}:1:1: mesh file not found")
    if smooth is not None and not isinstance(smooth, bool) and not 0 <= smooth <= np.pi:
        raise ValueError(
            f"load_mesh: smooth must be None, a bool or an angle in [0, pi], got {smooth}"
        )
    try:
        vertices, faces, given = _read(path)
    except SceneError:
        raise
    except Exception as e:  # trimesh raises many exception types for bad files
        raise SceneError(f"{path}:1:1: cannot read the mesh ({type(e).__name__}: {e})") from None
    if not np.all(np.isfinite(vertices)):
        raise SceneError(f"{path}:1:1: the mesh has non-finite vertex coordinates")
    normals = None
    if smooth is None:
        normals = given
    elif smooth is not False:  # smoothing needs shared vertices (an STL repeats them per face)
        import trimesh

        merged = trimesh.Trimesh(vertices, faces, process=False)
        merged.merge_vertices()
        if smooth is not True:  # a crease angle: split the vertices along the sharp edges
            merged = trimesh.graph.smooth_shade(merged, angle=float(smooth))
        vertices, faces = np.asarray(merged.vertices, float), np.asarray(merged.faces, np.int32)
        normals = vertex_normals(vertices, faces) if smooth is True else merged.vertex_normals
    return TriangleMesh(vertices, faces, normals, material, transform)
