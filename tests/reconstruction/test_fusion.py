"""rgbd-repair fuse: a sequence with poses (and without: Open3D's odometry) into a TSDF mesh and a
point cloud; the Rerun log of a repaired recording, opened with rerun's own reader."""

from __future__ import annotations

import numpy as np
import pytest

from tests.support import N, _tum_folder, write_ros_bag

pytest.importorskip("open3d", reason="the 'mesh' extra (Open3D) is not installed")


def test_fuse_folder_with_poses_and_odometry(tmp_path, frames, weights, cli):  # noqa: F811
    import open3d as o3d

    from rgbd_repair.reconstruction.fusion import surface_distances

    root = _tum_folder(tmp_path / "tum", frames)
    for extra in ([], ["--odometry", "--no-repair"], ["--no-temporal", "--fills", "together"],
                  ["--max-error", "0.05", "--weights", "default"]):
        out = tmp_path / f"mesh{len(extra)}.ply"
        rc, stdout, err = cli("fuse", "--input", root, "--out", out, "--weights", weights, "--quiet",
                              *extra)
        assert rc == 0, err
        assert f"fused {N}" in stdout and ("odometry" in stdout) == ("--odometry" in extra)
        mesh = o3d.io.read_triangle_mesh(str(out))
        cloud = o3d.io.read_point_cloud(str(tmp_path / f"mesh{len(extra)}_cloud.ply"))
        assert len(mesh.triangles) > 100 and len(cloud.points) > 100
    # the default bound where the weights have an error head (default's), every fill with --all-fills
    for extra, said in (([], "within a 0.2 m bound"), (["--all-fills"], "every fill")):
        rc, stdout, err = cli("fuse", "--input", root, "--out", tmp_path / "b.ply", "--weights", "default", "--quiet",
                              "--limit", "3", *extra)
        assert rc == 0 and said in stdout, (stdout, err)
    rc, _, err = cli("fuse", "--input", root, "--out", tmp_path / "b.ply", "--weights", "default", "--all-fills",
                     "--max-error", "0.1", "--quiet")
    assert rc == 2 and "give one" in err
    pts = np.asarray(cloud.points)
    s = surface_distances(pts, pts)
    assert s["completeness"] == 1.0 and s["accuracy_mean_m"] == 0.0
    rc, _, err = cli("fuse", "--input", root, "--out", tmp_path / "m.obj", "--weights", weights, "--quiet")
    assert rc == 2 and "PLY" in err
    rc, _, err = cli("fuse", "--input", root, "--out", tmp_path / "m.ply", "--no-repair", "--temporal", "--quiet")
    assert rc == 2 and "drop --no-repair" in err
    rc, stdout, err = cli("fuse", "--input", root, "--out", tmp_path / "r.ply", "--weights", weights, "--temporal",
                          "--refine-poses", "--quiet")
    assert rc == 0 and f"fused {N}" in stdout, err
    rc, _, err = cli("fuse", "--input", root, "--out", tmp_path / "m.ply", "--weights", weights, "--refine-poses",
                     "--no-temporal", "--quiet")
    assert rc == 2 and "drop --no-temporal" in err and not (tmp_path / "m.ply").exists()
    rc, _, err = cli("fuse", "--input", root, "--out", tmp_path / "m.ply", "--weights", weights, "--max-error", "0.05",
                     "--quiet")
    assert rc == 2 and "error head" in err  # the random test weights have none


def test_rerun_log_reads_back(tmp_path, frames, weights, cli):  # noqa: F811
    pytest.importorskip("rerun", reason="the 'viewer' extra (rerun-sdk) is not installed")
    from rerun.chunk import RrdReader

    bag = write_ros_bag(tmp_path / "b", frames, "sqlite3")
    rrd = tmp_path / "log.rrd"
    rc, _, err = cli("repair", "--input", bag, "--out", f"{tmp_path / 'pngs'}/", "--weights", weights, "--quiet",
                     "--rerun", rrd)
    assert rc == 0, err
    store = RrdReader(rrd).stream().collect()
    text = store.summary() + str(store.schema())
    for entity in ("/world/camera/image/rgb", "/world/camera/raw_depth", "/world/camera/image/depth",
                   "/world/camera/filled", "/world/camera/image"):
        assert entity in text, (entity, text[:2000])
    assert "DepthImage" in text and "Pinhole" in text
