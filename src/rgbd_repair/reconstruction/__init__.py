"""Reconstruction with Open3D: RGB-D odometry, TSDF fusion, Poisson meshes."""

from .fusion import FusionResult, fuse_frames, surface_distances, write_mesh
from .mesh import poisson_mesh
from .odometry import rgbd_odometry

__all__ = ['FusionResult', 'fuse_frames', 'write_mesh', 'surface_distances', 'poisson_mesh', 'rgbd_odometry']
