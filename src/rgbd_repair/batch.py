"""``rgbd_repair.batch``: the public name of the Ray engine, :mod:`rgbd_repair.pipeline.ray_engine`
(``repair_dataset``, ``read_manifest``, ``BatchSummary`` ...)."""

from .pipeline.ray_engine import MANIFEST_NAME, BatchSummary, read_manifest, repair_dataset, run_dataset, verify_record

__all__ = ["MANIFEST_NAME", "BatchSummary", "read_manifest", "repair_dataset", "run_dataset", "verify_record"]
