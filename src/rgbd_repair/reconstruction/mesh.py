"""Poisson surface meshes through Open3D."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core import extras
from ..core.errors import RgbdError


def poisson_mesh(points: np.ndarray, colors: np.ndarray, path: str | os.PathLike, depth: int = 9) -> int:
    """Poisson surface reconstruction through Open3D; writes a PLY mesh, returns its triangle count."""
    o3d = extras.open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pc.colors = o3d.utility.Vector3dVector(colors.astype(np.float64) / 255.0)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=30))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth)
    dens = np.asarray(dens)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, 0.02))
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if not o3d.io.write_triangle_mesh(str(tmp), mesh):
        raise RgbdError(f"{path}: Open3D could not write the mesh")
    os.replace(tmp, path)
    return len(mesh.triangles)
