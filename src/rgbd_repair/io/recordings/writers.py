"""The repaired sequence written back: a bag of the input's kind or a folder of depth files."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np

from ...core.errors import RgbdError
from ...core.extras import require
from ...core.files import write_all, write_bytes_atomic
from ...io.depth import get_format, write_depth
from ...io.images import write_rgb
from ..confidence import write_error
from .bags import depth_from_metres
from .frame import RecordedFrame, RecordingState
from .poses import write_trajectory


class _FolderOutput:
    """A TUM-style folder: depth/NAME.png (16-bit, ``fmt``), rgb/NAME.png, error/NAME.png (the
    expected error of each fill, 16-bit mm, where the repair has a confidence), associations.txt,
    camera.json (intrinsics and depth format, read back by :func:`open_recording`) and
    groundtruth.txt when the frames have poses. ``rgbd-repair fuse --input`` reads it."""

    def __init__(self, out: Path, fmt: str, grid: str = "center"):
        self.out, self.fmt, self.grid = out, get_format(fmt), grid
        if self.fmt.kind == "float" or self.fmt.bits != 16:
            self.fmt = get_format("uint16_mm")
        for d in (out, out / "depth", out / "rgb"):
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise RgbdError(f"{d}: cannot create the output folder ({e.strerror}); choose another --out") from None
        self.rows, self.stamps, self.poses, self.names = [], [], [], set()
        self.intr = None

    def write(self, frame: RecordedFrame, res) -> str:
        name = frame.name or f"{frame.index:06d}"
        if name in self.names:
            name = f"{name}_{frame.index:06d}"
        self.names.add(name)
        est = np.ones(res.depth.shape, bool) if res.measured is None else ~res.measured
        writes = [(self.out / "depth" / f"{name}.png", lambda p: write_depth(p, res.depth, self.fmt, est)),
                  (self.out / "rgb" / f"{name}.png", lambda p: write_rgb(p, res.rgb))]
        if res.error is not None:  # the confidence: expected absolute error of each fill, 16-bit mm (0: measured)
            (self.out / "error").mkdir(exist_ok=True)
            writes.append((self.out / "error" / f"{name}.png", lambda p: write_error(p, res.error, res.filled)))
        write_all(writes)  # the frame's files all, or none of them
        self.rows.append(f"{frame.timestamp:.6f} rgb/{name}.png {frame.timestamp:.6f} depth/{name}.png")
        if frame.pose is not None:
            self.stamps.append(frame.timestamp)
            self.poses.append(frame.pose)
        if frame.intrinsics is not None and self.intr is None:
            self.intr = frame.intrinsics if res.scale == 1 else frame.intrinsics.scaled(res.scale, self.grid)
        return name

    def abort(self) -> None:
        """Stopped by the user: the frames written so far stay, each complete; no index is written."""

    def close(self) -> None:
        write_bytes_atomic(self.out / "associations.txt", ("\n".join(self.rows) + "\n").encode() if self.rows else b"")
        cam = {"depth_format": self.fmt.name}
        if self.intr is not None:
            cam.update(fx=self.intr.fx, fy=self.intr.fy, cx=self.intr.cx, cy=self.intr.cy,
                       width=self.intr.width, height=self.intr.height)
        write_bytes_atomic(self.out / "camera.json", (json.dumps(cam, indent=1) + "\n").encode())
        if self.poses:
            write_trajectory(self.out / "groundtruth.txt", self.stamps, self.poses)


class _BagOutput:
    """A new bag of the input's kind: every input message copied, the repaired depth on
    ``<depth topic>_repaired`` in the input's encoding (and, at --scale > 1, its CameraInfo on
    ``<info topic>_repaired``; with ``confidence``, each fill's expected error on ``<depth
    topic>_error``, 32FC1 metres). Written under a temporary name, renamed on close (also after a
    fault, holding what was read before it)."""

    def __init__(self, out: Path, storage: str, meta: dict, rec: RecordingState, scale: int, grid: str,
                 confidence: bool = False):
        self.out, self.rec, self.scale, self.grid = out, rec, scale, grid
        self.reader = meta["reader"]
        self.ts = self.reader.typestore
        self.ros1 = storage == "ros1"
        if self.ros1 and out.suffix != ".bag":
            raise RgbdError(f"{out}: the input is a ROS 1 bag; name the output *.bag, or end --out with / for PNGs")
        if not self.ros1 and out.suffix == ".bag":
            raise RgbdError(f"{out}: the input is a ROS 2 bag; name the output folder without .bag (or *.db3, "
                            "*.mcap), or end --out with / for PNGs")
        if out.suffix in (".db3", ".mcap"):
            storage = out.suffix[1:].replace("db3", "sqlite3")
        self.storage = storage
        if not out.parent.is_dir():
            raise RgbdError(f"{out}: the output folder {out.parent} does not exist; create it first")
        if out.is_dir():
            raise RgbdError(f"{out}: exists already; remove it or choose another --out")
        self.tmp = out.with_name(f".{out.name}.partial")
        if self.tmp.is_dir():
            shutil.rmtree(self.tmp)
        elif self.tmp.exists():
            self.tmp.unlink()
        if self.ros1:
            Writer = require("rosbags.rosbag1").Writer
            self.writer = Writer(self.tmp)
        else:
            r2 = require("rosbags.rosbag2")
            plugin = r2.StoragePlugin.MCAP if storage == "mcap" else r2.StoragePlugin.SQLITE3
            self.writer = r2.Writer(self.tmp, version=9, storage_plugin=plugin)
        self.writer.open()
        self.map: dict[int, object] = {}
        by_key: dict[tuple, object] = {}
        for c in self.reader.connections:
            key = (c.topic, c.msgtype, repr(c.ext))
            if key not in by_key:
                by_key[key] = self._add(c.topic, c)
            self.map[c.id] = by_key[key]
        dtopic = meta["depth"][0].topic
        if any(c.topic == f"{dtopic}_repaired" for c in self.reader.connections):
            raise RgbdError(f"{rec.path}: already has a {dtopic}_repaired topic; repair the original recording")
        self.depth_out = self._add(f"{dtopic}_repaired", meta["depth"][0])
        # the confidence: the expected absolute error of each fill, 32FC1 metres (0 at measured pixels)
        self.error_out = self._add(f"{dtopic}_error", meta["depth"][0]) if confidence else None
        self.info_out = None
        if scale > 1 and meta["info"]:
            self.info_out = self._add(f"{meta['info'][0].topic}_repaired", meta["info"][0])
        self.info_msg = None
        self.info_ids = {c.id for c in meta["info"]}

    def _add(self, topic: str, c):
        if self.ros1:
            return self.writer.add_connection(topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                                              callerid=c.ext.callerid, latching=c.ext.latching)
        kw = {}
        if c.msgdef.data and c.digest:
            kw = {"msgdef": c.msgdef.data, "rihs01": c.digest}
        else:
            kw = {"typestore": self.ts}
        ext = c.ext
        return self.writer.add_connection(topic, c.msgtype, serialization_format=getattr(ext, "serialization_format", "cdr"),
                                          offered_qos_profiles=getattr(ext, "offered_qos_profiles", ()), **kw)

    def copy(self, conn, t_ns: int, raw) -> None:
        self.writer.write(self.map[conn.id], t_ns, raw)
        if conn.id in self.info_ids and self.info_out is not None:
            self.info_msg = (conn.msgtype, self.reader.deserialize(raw, conn.msgtype))

    def _ser(self, msg, msgtype: str):
        return self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)

    def write(self, frame: RecordedFrame, res) -> str:
        msg, t_ns, enc = frame.meta["msg"], frame.meta["t_ns"], frame.meta["encoding"]
        est = np.ones(res.depth.shape, bool) if res.measured is None else ~res.measured
        arr = depth_from_metres(res.depth, enc, est, self.rec.nan_missing, self.rec.units, where=self.out)
        h, w = arr.shape
        data = np.frombuffer(arr.astype("<f4" if enc == "32FC1" else "<u2").tobytes(), np.uint8)
        out_msg = dataclasses.replace(msg, height=h, width=w, step=w * arr.itemsize, is_bigendian=0, data=data)
        self.writer.write(self.depth_out, t_ns, self._ser(out_msg, self.depth_out.msgtype))
        if self.error_out is not None and res.error is not None:
            err = np.ascontiguousarray(res.error, "<f4")
            err_msg = dataclasses.replace(msg, height=h, width=w, encoding="32FC1", step=w * 4, is_bigendian=0,
                                          data=np.frombuffer(err.tobytes(), np.uint8))
            self.writer.write(self.error_out, t_ns, self._ser(err_msg, self.error_out.msgtype))
        if self.info_out is not None and self.info_msg is not None:
            self.writer.write(self.info_out, t_ns, self._ser(_scaled_info(self.info_msg[1], res.scale, self.grid, msg.header),
                                                             self.info_msg[0]))
        return frame.name

    def close(self) -> None:
        self.writer.close()
        if self.ros1:
            os.replace(self.tmp, self.out)
        elif self.out.suffix in (".db3", ".mcap"):
            f = next(p for p in self.tmp.iterdir() if p.suffix == self.out.suffix)
            os.replace(f, self.out)
            shutil.rmtree(self.tmp, ignore_errors=True)
        else:
            os.replace(self.tmp, self.out)

    def abort(self) -> None:
        """Stopped by the user (Ctrl-C, SIGTERM): no output at all, the temporary bag removed."""
        try:
            self.writer.close()
        finally:
            if self.tmp.is_dir():
                shutil.rmtree(self.tmp, ignore_errors=True)
            elif self.tmp.exists():
                self.tmp.unlink()


def _scaled_info(msg, s: int, grid: str, header):
    up = hasattr(msg, "K")
    K = np.asarray(msg.K if up else msg.k, np.float64).reshape(3, 3)
    P = np.asarray(msg.P if up else msg.p, np.float64).reshape(3, 4)
    off = (s - 1) / 2.0 if grid == "center" else 0.0
    K2, P2 = K.copy(), P.copy()
    K2[:2] *= s
    P2[:2] *= s
    K2[0, 2] += off
    K2[1, 2] += off
    P2[0, 2] += off
    P2[1, 2] += off
    kw = {("K" if up else "k"): K2.reshape(-1), ("P" if up else "p"): P2.reshape(-1)}
    return dataclasses.replace(msg, header=header, width=msg.width * s, height=msg.height * s, **kw)


def _out_is_folder(out: str) -> bool:
    return str(out).endswith(("/", os.sep))
