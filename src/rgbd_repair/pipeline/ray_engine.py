"""Dataset-scale repair on Ray: folder mode, run by a pool of Ray actors on one machine or a cluster.

    rgbd-repair repair --rgb-dir rgb/ --depth-dir depth/ --out-dir repaired/ --engine ray
    rgbd-repair repair --associations assoc.txt --camera tum --out-dir repaired/ --engine ray --address HEAD:6379

Python::

    from rgbd_repair.batch import repair_dataset
    summary = repair_dataset("repaired/", rgb_dir="rgb/", depth_dir="depth/", weights="realtime")

The frame list is folder mode's (paired folders or a TUM association file), cut into batches that
the driver hands to a fixed pool of Ray actors (Ray Core: ``ray.remote`` on a class, one batch in
flight per actor); each actor loads the weights once and repairs frames with folder mode's own
code (reading, the network, writing: every file atomically, a temporary file then a rename). The driver appends one JSON line
per finished frame to ``rgbd-repair-manifest.jsonl`` in the output folder and fsyncs it after every
batch, so a crash of the driver leaves a valid manifest of what finished (a torn last line is
ignored on reading).

A record names the run's settings (a hash of command, weights, formats, scale ...), the inputs'
size and modification time, and each output's path (relative to the output folder), size and
sha256. A rerun of the same command skips a frame when its last record has the same settings and
inputs and every output on disk still has that size and hash (the actor checks, so verification is
spread over the cluster like the work); every other frame is repaired again. A frame that cannot
be repaired (a corrupt file, a size mismatch) gets a ``failed`` record with the reason and the run
goes on; exit status 1 as in folder mode. An actor that dies (killed, out of memory, a node lost)
is replaced by a new one and its batch retried (``retries`` times); a batch that still fails is
reported frame by frame as failed, the rest of the run goes on, and a rerun repairs exactly what is missing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from tqdm import tqdm

from ..core import extras
from ..core.errors import RgbdError
from ..core.version import __version__
from ..nn.weights import get_weight_set, sha256_of
from .folder import FrameWorker, folder_pairs, prepare_out_dir
from .frames import FrameJob
from .options import RepairOptions

MANIFEST_NAME = "rgbd-repair-manifest.jsonl"


DEFAULT_BATCH_SIZE = 4


DEFAULT_RETRIES = 3


DEFAULT_CONNECT_TIMEOUT_S = 15.0  # how long a cluster address may take to answer




@dataclass
class BatchSummary:
    """What a run did. ``failed``: (frame, reason) of frames without a complete output."""

    total: int
    written: int
    skipped: int
    failed: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0
    manifest: Path | None = None
    unpaired: list[str] = field(default_factory=list)
    workers: int = 0
    run_id: str = ""
    started_at: float = 0.0  # time.time() when the run began
    startup_seconds: float = 0.0  # until the first frame came back: Ray, the actors, their weights

    @property
    def running_frames_per_second(self) -> float:
        """Frames written per second once the workers ran (what the progress bar reads)."""
        return self.written / max(self.seconds - self.startup_seconds, 1e-9)

    @property
    def exit_status(self) -> int:
        return 1 if self.failed else 0

    @property
    def frames_per_second(self) -> float:
        return self.written / max(self.seconds, 1e-9)


def _file_entry(out_dir: Path, path: Path) -> dict:
    return {"path": os.path.relpath(path, out_dir), "size": path.stat().st_size, "sha256": sha256_of(path)}


def _input_stat(path: Path) -> list[int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def verify_record(out_dir: str | os.PathLike, record: dict) -> bool:
    """True when every output a manifest record lists is on disk with its size and sha256."""
    out_dir = Path(out_dir)
    outputs = record.get("outputs")
    if record.get("status") != "ok" or not outputs:
        return False
    for o in outputs:
        p = out_dir / o["path"]
        try:
            if p.stat().st_size != o["size"] or sha256_of(p) != o["sha256"]:
                return False
        except OSError:
            return False
    return True


def read_manifest(out_dir: str | os.PathLike) -> dict[str, dict]:
    """The last record of each frame in the output folder's manifest ({} when there is none).
    Lines that are not complete JSON (the tail of a run that crashed mid-write) are ignored."""
    path = Path(out_dir) / MANIFEST_NAME
    records: dict[str, dict] = {}
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return records
    except OSError as e:
        raise RgbdError(f"{path}: cannot be read ({e.strerror}); check its permissions") from None
    for line in text.splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("frame"), str):
            records[rec["frame"]] = rec
    return records


class _Manifest:
    """Append-only JSON lines, one ``os.write`` and an fsync per batch; a lock keeps a second run out."""

    def __init__(self, path: Path) -> None:
        import fcntl

        self.path = path
        try:
            self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
        except OSError as e:
            raise RgbdError(f"{path}: cannot write the manifest ({e.strerror}); choose a writable --out-dir") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            raise RgbdError(f"{path}: another run is writing into this output folder; wait for it to finish "
                            "or choose another --out-dir") from None
        size = os.fstat(self.fd).st_size
        self._newline = False
        if size:  # a torn last line from a crash: start on a line of our own
            with open(path, "rb") as fh:
                fh.seek(size - 1)
                self._newline = fh.read(1) != b"\n"

    def append(self, records: list[dict]) -> None:
        if not records:
            return
        data = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records).encode()
        if self._newline:
            data, self._newline = b"\n" + data, False
        os.write(self.fd, data)
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


def _settings(job: FrameJob) -> dict:
    """What decides an output's bytes: a frame repaired with other settings is repaired again."""
    return {**job.settings(), "version": __version__}


def _settings_id(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


class FrameRepairer:
    """One Ray actor: loads the weights once, then repairs batches of frames with folder mode's code.
    A batch is a list of rows ``frame``, ``rgb``, ``depth``, ``previous`` (the frame's last manifest
    record as JSON when it may be skipped, else ""); :meth:`repair` returns one record per frame."""

    def __init__(self, job: dict, out_dir: str, threads: int, device: str = "cpu") -> None:
        torch.set_num_threads(max(1, threads))
        job = FrameJob.from_dict(job)
        if device != "cpu":
            job = replace(job, repair=replace(job.repair, device=device))
        self.job, self.out_dir = job, Path(out_dir)
        self.settings = _settings_id(_settings(job))
        self.frames = FrameWorker(job, self.out_dir)  # folder mode's worker, in this process
        self.worker = f"{socket.gethostname()}:{os.getpid()}"

    def _one(self, frame: str, rgb: Path, depth: Path, previous: str) -> dict:
        t0 = time.perf_counter()
        inputs = [_input_stat(rgb), _input_stat(depth)]
        if previous:
            rec = json.loads(previous)
            if rec.get("settings") == self.settings and rec.get("inputs") == inputs and verify_record(self.out_dir, rec):
                return {"frame": frame, "status": "verified"}
        _, err = self.frames.run(frame, rgb, depth)
        base = {"frame": frame, "rgb": str(rgb), "depth": str(depth), "worker": self.worker}
        if err is not None:
            return {**base, "status": "failed", "error": err}
        *files, confidence = self.job.outputs(self.out_dir, frame)
        files = [p for p in files if p is not None]
        if confidence is not None and confidence.exists():  # written only where a fill has one
            files.append(confidence)
        outputs = [_file_entry(self.out_dir, p) for p in files]
        return {**base, "status": "ok", "settings": self.settings, "inputs": inputs, "outputs": outputs,
                "ms": round(1e3 * (time.perf_counter() - t0), 1)}

    def repair(self, rows: list[dict]) -> list[dict]:
        return [self._one(r["frame"], Path(r["rgb"]), Path(r["depth"]), r["previous"]) for r in rows]


@contextlib.contextmanager
def _quiet_stderr(enabled: bool):
    """Ray's C++ core writes notices straight to file descriptor 2 (e.g. one per actor pool about
    constructor arguments in the object store); while Ray runs, fd 2 goes to /dev/null and our own
    progress and messages go to the saved stderr that this yields. ``--debug`` keeps Ray's lines."""
    if not enabled:
        yield sys.stderr
        return
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    os.close(devnull)
    stream = os.fdopen(os.dup(saved), "w", buffering=1, encoding=sys.stderr.encoding or "utf-8", errors="replace")
    try:
        yield stream
    finally:
        stream.flush()
        stream.close()
        os.dup2(saved, 2)
        os.close(saved)


@contextlib.contextmanager
def _ray_session(ray, address: str | None):
    """Join ``address``, or reuse an initialised Ray, or start a quiet local one with this machine's cores."""
    if ray.is_initialized():
        yield False
        return
    opts = dict(log_to_driver=False, logging_level=logging.ERROR, configure_logging=True)
    try:
        if address:
            ray.init(address=address, **opts)
        else:
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            # "local": a Ray of this run's own, even where 'ray start' left a cluster on this machine
            # (ray.init() would join that one, and refuse num_cpus there); --address auto joins it
            ray.init(address="local", num_cpus=os.cpu_count() or 1, include_dashboard=False, **opts)
    except (ConnectionError, RuntimeError, ValueError) as e:
        where = f"the Ray cluster at {address}" if address else "a local Ray"
        fix = ("check the address ('ray start --head' prints it) and that this machine can reach it"
               if address else "see 'ray status', or start a cluster with 'ray start --head' and pass --address")
        raise RgbdError(f"cannot start or join {where} ({str(e).splitlines()[0] if str(e) else type(e).__name__}); {fix}") from None
    try:
        yield True
    finally:
        ray.shutdown()


def check_address(address: str, timeout: float = DEFAULT_CONNECT_TIMEOUT_S) -> None:
    """The head of the Ray cluster at ``address`` (``HOST:PORT``, ``ray://HOST:PORT`` or ``auto``) answers
    a TCP connection within ``timeout`` seconds; else one clear error (``ray.init`` itself waits
    for an absent cluster without end, deaf to Ctrl-C)."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise RgbdError(f"--address {address}: give the head's HOST:PORT ('ray start --head' prints it, e.g. "
                        "10.0.0.5:6379), ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as e:
        why = "no answer" if isinstance(e, TimeoutError) else (e.strerror or type(e).__name__)
        raise RgbdError(f"--address {address}: no Ray cluster answered within {timeout:g} s ({why}); start one with "
                        "'ray start --head' and pass the address it prints, or raise --connect-timeout") from None


def _pool(ray, workers: int | None, gpus: float) -> tuple[int, float, int]:
    """(actors, CPUs per actor, torch threads per actor) for the cluster Ray reports."""
    res = ray.cluster_resources()
    cpus = max(1, int(res.get("CPU", 1)))
    if gpus > 0:
        have = res.get("GPU", 0)
        if have <= 0:
            raise RgbdError("--num-gpus-per-worker: the Ray cluster has no GPU; leave the option out to run on CPUs")
        if gpus > have:
            raise RgbdError(f"--num-gpus-per-worker {gpus:g}: the cluster has {have:g} GPUs; give at most {have:g}")
        n = workers or max(1, int(have // gpus))
        return n, 1, 1
    n = workers or cpus
    per = max(1, cpus // n)
    return n, per, per


def _remove_stale_temporaries(job: FrameJob, out_dir: Path, stems: list[str]) -> None:
    """Temporary files a killed worker left behind (``.NAME.XXXXXXXX.tmp`` of core.files.write_bytes_atomic),
    for this run's output names only; the manifest lock keeps every other run of ours out meanwhile."""
    names = {p.name for s in stems for p in job.outputs(out_dir, s) if p is not None}
    for entry in os.scandir(out_dir):
        n = entry.name
        if n.startswith(".") and n.endswith(".tmp") and n[1:-4].rsplit(".", 1)[0] in names:
            with contextlib.suppress(OSError):
                os.unlink(entry.path)


def run_dataset(job: FrameJob, pairs: list[tuple[str, Path, Path]], out_dir: str | os.PathLike, *,
                unpaired: list[str] | None = None, workers: int | None = None, address: str | None = None,
                num_gpus_per_worker: float = 0.0, batch_size: int = DEFAULT_BATCH_SIZE,
                retries: int = DEFAULT_RETRIES, progress: bool = False, debug: bool = False,
                connect_timeout: float = DEFAULT_CONNECT_TIMEOUT_S) -> BatchSummary:
    """The frames ``pairs`` (``(stem, rgb, depth)``, as :func:`rgbd_repair.pipeline.folder.folder_pairs`
    gives them) run through ``job`` by a pool of Ray actors, into ``out_dir`` with its manifest."""
    if batch_size < 1:
        raise RgbdError(f"batch size {batch_size}: give at least 1")
    if workers is not None and workers < 1:
        raise RgbdError(f"--workers {workers}: give at least 1")
    if num_gpus_per_worker < 0:
        raise RgbdError(f"--num-gpus-per-worker {num_gpus_per_worker:g}: give 0 (CPU) or more")
    ray = extras.ray()
    if address and not ray.is_initialized():
        check_address(address, connect_timeout)  # before anything is created
    out_dir = prepare_out_dir(Path(out_dir).absolute())
    if Path(str(job.repair.weights)).exists():
        job = replace(job, repair=replace(job.repair, weights=str(Path(job.repair.weights).absolute())))
    else:  # an unknown name fails here, once, not in every actor
        get_weight_set(str(job.repair.weights))
    seen: set[str] = set()
    frames = []
    for stem, rgb, depth in pairs:  # a frame named twice (an association file) is written once
        if stem not in seen:
            seen.add(stem)
            frames.append((stem, Path(rgb).absolute(), Path(depth).absolute()))
    settings = _settings(job)
    sid = _settings_id(settings)
    manifest = _Manifest(out_dir / MANIFEST_NAME)
    try:
        _remove_stale_temporaries(job, out_dir, [f[0] for f in frames])
        previous = read_manifest(out_dir)
        rows = []
        for stem, rgb, depth in frames:
            rec = previous.get(stem)
            ok = rec is not None and rec.get("status") == "ok" and rec.get("settings") == sid
            rows.append({"frame": stem, "rgb": str(rgb), "depth": str(depth), "previous": json.dumps(rec) if ok else ""})
        run_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}"
        manifest.append([{"run": run_id, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "engine": "ray",
                          "settings": sid, "settings_detail": settings, "frames": len(rows)}])
        summary = BatchSummary(total=len(rows), written=0, skipped=0, manifest=manifest.path,
                               unpaired=list(unpaired or []), run_id=run_id)
        t0 = summary.started_at = time.time()
        if rows:
            with _quiet_stderr(not debug) as err, _ray_session(ray, address):
                _execute(ray, job, out_dir, workers, rows, manifest, summary, run_id, num_gpus_per_worker,
                         batch_size, retries, progress, err)
        summary.seconds = time.time() - t0
        summary.failed.sort()
        _remove_stale_temporaries(job, out_dir, [f[0] for f in frames])  # of actors killed during this run
        manifest.append([{"run": run_id, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "written": summary.written,
                          "skipped": summary.skipped, "failed": len(summary.failed),
                          "seconds": round(summary.seconds, 2)}])
    finally:
        manifest.close()
    return summary


def _execute(ray, job: FrameJob, out_dir: Path, workers: int | None, rows, manifest, summary, run_id, gpus,
             batch_size, retries, progress, err) -> None:
    """Batches of ``rows`` through a fixed pool of actors, one batch in flight per actor; the records
    of each finished batch go to the manifest before the next is handed out. A batch whose actor died
    goes back to the front of the queue on a new actor, up to ``retries`` times; then its frames are
    reported failed and the run goes on. An actor whose constructor fails stops the run (every other
    actor would fail the same way): what finished is in the manifest.

    Ray does not restart an actor here (``max_restarts=0``): the driver replaces a dead one and
    resubmits its batch itself, so what is retried, how often and when to stop are this function's
    (Ray Data's own actor restarts, used before, once stalled a run after a kill)."""

    from ray.exceptions import RayActorError, RayTaskError

    workers, cpus, threads = _pool(ray, workers, gpus)
    batches = [rows[i:i + batch_size] for i in range(0, len(rows), batch_size)]
    workers = min(workers, len(batches))
    summary.workers = workers
    queue, tries = deque(range(len(batches))), [0] * len(batches)
    pending = {r["frame"]: r for r in rows}  # frames without a record yet
    actor = ray.remote(num_cpus=cpus, num_gpus=gpus if gpus > 0 else 0, max_restarts=0)(FrameRepairer)

    def start():
        return actor.remote(job.as_dict(), str(out_dir), threads, "cuda" if gpus > 0 else "cpu")

    actors = [start() for _ in range(workers)]
    idle, running = list(range(workers)), {}  # running: object ref -> (actor slot, batch index)
    def recs_time(recs: list[dict]) -> float:  # the batch's own work, which is not start-up
        return sum(r.get("ms", 0.0) for r in recs) / 1e3

    bar = tqdm(total=len(rows), unit="frame", desc=f"{job.command} (ray, {workers} workers)", disable=not progress,
               file=err)

    def record(recs: list[dict]) -> None:
        if not summary.startup_seconds:
            summary.startup_seconds = max(time.time() - summary.started_at - recs_time(recs), 0.0)
        new = []
        for rec in recs:
            pending.pop(rec["frame"], None)
            if rec["status"] == "verified":
                summary.skipped += 1
                continue
            rec["run"] = run_id
            new.append(rec)
            if rec["status"] == "ok":
                summary.written += 1
            else:
                summary.failed.append((rec["frame"], rec["error"]))
                bar.write(f"skipped {rec['frame']}: {rec['error']}", file=err)
        manifest.append(new)
        bar.update(len(recs))

    def lose(rs: list[dict], why: str) -> None:
        failed = [{"frame": r["frame"], "rgb": r["rgb"], "depth": r["depth"], "status": "failed", "error": why,
                   "run": run_id} for r in rs]
        for r in rs:
            pending.pop(r["frame"], None)
        manifest.append(failed)
        summary.failed += [(r["frame"], why) for r in rs]

    stopped = None
    try:
        while queue or running:
            while queue and idle:
                slot, b = idle.pop(), queue.popleft()
                running[actors[slot].repair.remote(batches[b])] = (slot, b)
            done = []
            while not done:  # a second at a time: ray.wait blocks in native code, deaf to signals until it returns
                done, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
            slot, b = running.pop(done[0])
            try:
                recs = ray.get(done[0])
            except RayActorError as e:
                if e.actor_init_failed:  # e.g. weights it cannot read: every actor would fail the same way
                    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
                    cause = lines[-1].removeprefix("rgbd_repair.core.errors.RgbdError: ") if lines else "no reason given"
                    stopped = f"a Ray worker could not start ({cause}); fix that, then rerun the same command"
                    break
                ray.kill(actors[slot], no_restart=True)
                actors[slot] = start()
                tries[b] += 1
                if tries[b] <= retries:
                    queue.appendleft(b)
                else:
                    lose(batches[b], "its Ray worker died on every retry (killed, out of memory or a crash in native "
                                     "code); rerun the same command to repair it")
            except RayTaskError as e:  # the batch itself raised (a frame's own error is a record, not this)
                cause = getattr(e, "cause", None) or e
                lines = str(cause).strip().splitlines()
                lose(batches[b], f"its Ray worker failed ({type(cause).__name__}: {lines[0] if lines else ''}); "
                                 "rerun the same command to repair it")
            else:
                record(recs)
            idle.append(slot)
    except Exception as e:  # the run itself broke (the cluster went away, a worker cannot start)
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        stopped = f"the Ray run stopped ({type(e).__name__}: {first}); rerun the same command to repair it"
    finally:
        bar.close()
        for a in actors:  # give the cluster its CPUs back now, not when the handles are collected
            with contextlib.suppress(Exception):
                ray.kill(a, no_restart=True)
    if stopped:
        lose(list(pending.values()), stopped)


def repair_dataset(out_dir: str | os.PathLike, rgb_dir: str | os.PathLike | None = None,
                   depth_dir: str | os.PathLike | None = None, associations: str | os.PathLike | None = None, *,
                   command: str = "repair", weights: str | os.PathLike = "default", backend: str = "torch",
                   camera: str | None = None, depth_format: str | None = None, out_format: str | None = None,
                   scale: int = 1, lr_grid: str = "center", drop_outliers: bool = False, keep_measured: bool = True,
                   save_mask: bool = False, save_preview: bool = False, workers: int | None = None,
                   num_gpus_per_worker: float = 0.0, address: str | None = None,
                   batch_size: int = DEFAULT_BATCH_SIZE, retries: int = DEFAULT_RETRIES,
                   progress: bool = False, connect_timeout: float = DEFAULT_CONNECT_TIMEOUT_S) -> BatchSummary:
    """Repair a folder of frames (or a TUM association file) on Ray; the Python form of
    ``rgbd-repair COMMAND --rgb-dir ... --depth-dir ... --out-dir ... --engine ray``.

    ``workers``: actors (default: one per CPU of the cluster, or one per ``num_gpus_per_worker``
    GPUs); ``address``: a running cluster (default: the Ray this process already runs, else a local
    one with this machine's cores); ``retries``: how often a batch whose actor died is retried.
    Returns a :class:`BatchSummary`; ``summary.exit_status`` is the command line's."""
    if not (rgb_dir and depth_dir) and not associations:
        raise RgbdError("give rgb_dir and depth_dir, or associations")
    job = FrameJob(command, RepairOptions(weights=str(weights), backend=backend, camera=camera,
                                          drop_outliers=drop_outliers), depth_format=depth_format,
                   out_format=out_format, scale=scale, lr_grid=lr_grid, keep_measured=keep_measured,
                   save_mask=save_mask, save_preview=save_preview)
    pairs, unpaired = folder_pairs(rgb_dir, depth_dir, associations)
    return run_dataset(job, pairs, out_dir, unpaired=unpaired, workers=workers, address=address,
                       num_gpus_per_worker=num_gpus_per_worker, batch_size=batch_size, retries=retries,
                       progress=progress, connect_timeout=connect_timeout)
