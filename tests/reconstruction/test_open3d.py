"""What the installed Open3D really does: its hashed TSDF volume integrates a flat wall, and the
project's fusion uses that volume (not the uniform fallback) with it."""

import numpy as np
import pytest

from rgbd_repair.core.geometry import Intrinsics
from rgbd_repair.io.recordings import RecordedFrame

o3d = pytest.importorskip("open3d", reason="the 'mesh' extra (Open3D) is not installed")


def _wall(n: int = 3, w: int = 640, h: int = 480, z: float = 1.5):
    K = Intrinsics(525.0, 525.0, 319.5, 239.5, w, h)
    rgb = np.full((h, w, 3), 128, np.uint8)
    return [RecordedFrame(rgb, np.full((h, w), z, np.float32), i / 30.0, K, np.eye(4), i, f"{i}") for i in range(n)]


def test_scalable_tsdf_volume_integrates_a_flat_wall():
    K = o3d.camera.PinholeCameraIntrinsic(640, 480, 525.0, 525.0, 319.5, 239.5)
    depth = o3d.geometry.Image(np.full((480, 640), 1500, np.uint16))
    colour = o3d.geometry.Image(np.full((480, 640, 3), 128, np.uint8))
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(colour, depth, depth_scale=1000.0, depth_trunc=4.0,
                                                              convert_rgb_to_intensity=False)
    vol = o3d.pipelines.integration.ScalableTSDFVolume(voxel_length=0.01, sdf_trunc=0.04,
                                                       color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8)
    vol.integrate(rgbd, K, np.eye(4))
    pts = np.asarray(vol.extract_point_cloud().points)
    assert len(pts) > 20000, (f"Open3D {o3d.__version__}: ScalableTSDFVolume integrated {len(pts)} points of a flat "
                              "wall; install the version the 'mesh' extra names")
    assert np.allclose(pts[:, 2], 1.5, atol=0.02)  # on the wall


def test_fusion_uses_the_hashed_volume(capsys):
    from rgbd_repair.reconstruction.fusion import fuse_frames

    res = fuse_frames(_wall(), voxel=0.02, max_depth=4.0)
    assert res.volume == "ScalableTSDFVolume" and "UniformTSDFVolume" not in capsys.readouterr().err
    pts = np.asarray(res.cloud.points)
    assert len(pts) > 5000 and np.allclose(pts[:, 2], 1.5, atol=0.03)
    assert len(res.mesh.triangles) > 1000
