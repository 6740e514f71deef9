"""--engine ray / rgbd_repair.batch on a real local Ray cluster (one for the session, started with
``ray start --head``; see conftest.ray_head): real files, real kills.

A frame whose colour file is a named pipe (FIFO) blocks the actor that reads it until the test
writes into the pipe, so a run cannot finish before the test has killed what it means to kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rgbd_repair.data.synthetic import demo_frame
from rgbd_repair.io.depth import read_depth_raw, write_depth
from rgbd_repair.io.images import write_rgb
from tests.support import free_port

W, H = 64, 48
N = 8
BLOCKED = "f001"  # the frame whose colour file is a FIFO: the second batch of size 1, handed out at the start,
# so the actor reading it is blocked on it whenever the test kills (the other actor has done 3 frames)


def make_frames(root: Path, n: int = N, fifo: str | None = None) -> tuple[Path, Path, bytes]:
    rgb_dir, depth_dir = root / "rgb", root / "depth"
    rgb_dir.mkdir(parents=True)
    depth_dir.mkdir()
    base = [demo_frame(W, H, seed=s) for s in range(3)]
    blocked = b""
    for i in range(n):
        f = base[i % len(base)]
        write_rgb(rgb_dir / f"f{i:03d}.png", np.roll(f.rgb, i, axis=1))
        write_depth(depth_dir / f"f{i:03d}.png", np.roll(f.depth_raw, i, axis=1), "uint16_mm")
    if fifo:
        path = rgb_dir / f"{fifo}.png"
        blocked = path.read_bytes()
        path.unlink()
        os.mkfifo(path)
    return rgb_dir, depth_dir, blocked


def unblock(rgb_dir: Path, data: bytes, frame: str = BLOCKED) -> None:
    """Replace the FIFO with the real file (no reader is left waiting on it)."""
    path = rgb_dir / f"{frame}.png"
    path.unlink()
    path.write_bytes(data)


def feed(rgb_dir: Path, data: bytes, frame: str = BLOCKED) -> threading.Thread:
    """Write the frame into its FIFO once a reader opens it (in a thread: open blocks until then)."""
    def run():
        for _ in range(100):
            try:  # a reader that opened and then died leaves the pipe broken: open it again for the next one
                with open(rgb_dir / f"{frame}.png", "wb") as fh:
                    fh.write(data)
                return
            except BrokenPipeError:
                time.sleep(0.05)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def frame_records(out_dir: Path) -> list[dict]:
    recs = []
    for line in (out_dir / "rgbd-repair-manifest.jsonl").read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if "frame" in r:
            recs.append(r)
    return recs


def _proc_table() -> dict[int, tuple[int, str]]:
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            out[int(d.name)] = (ppid, cmd)
    return out


def actor_pids(root_pid: int | None = None) -> list[int]:
    """Our repair actors' processes: descendants of this test process (its Ray) running FrameRepairer."""
    root_pid = root_pid or os.getpid()
    table = _proc_table()
    pids = []
    for pid, (_, cmd) in table.items():
        if "FrameRepairer" not in cmd:
            continue
        p = pid
        while p in table and p > 1 and p != root_pid:
            p = table[p][0]
        if p == root_pid:
            pids.append(pid)
    return pids


def wait_for(cond, timeout=300.0, what="condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _gone(pid: int) -> bool:
    """The process has exited (a zombie holds no file open) or been reaped."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return True


def _opening_a_fifo(pid: int) -> bool:
    """A thread of the process waits in open() for the other end of a FIFO (Linux: wait_for_partner)."""
    try:
        return any((t / "wchan").read_text().strip() == "wait_for_partner" for t in (Path("/proc") / str(pid) / "task").iterdir())
    except OSError:
        return False


def kill_actors_after(out_dir: Path, n_records: int, then=None, unblock_on_failure=None) -> dict:
    """In a thread: once the manifest holds n_records frames and an actor waits on the FIFO (on a busy
    machine the second actor may still be starting when the first has done its frames: it would escape
    the kill and then wait on the FIFO for ever), SIGKILL every repair actor, then call then(). If that
    never happens, unblock_on_failure() lets the run end (the test then fails instead of hanging)."""
    state: dict = {"killed": []}

    def run():
        try:
            wait_for(lambda: (out_dir / "rgbd-repair-manifest.jsonl").exists()
                     and len(frame_records(out_dir)) >= n_records and any(map(_opening_a_fifo, actor_pids())),
                     what=f"{n_records} frames in the manifest and an actor waiting on the FIFO")
            for pid in actor_pids():
                try:
                    os.kill(pid, signal.SIGKILL)
                    state["killed"].append(pid)
                except ProcessLookupError:
                    pass
            # then() may feed the FIFO: only once the killed actors are gone, else its writer can pair with
            # a dying reader, its data vanish with the pipe, and the retried reader wait for a writer for ever
            wait_for(lambda: all(_gone(pid) for pid in state["killed"]), timeout=60.0, what="the killed actors gone")
            state["at"] = len(frame_records(out_dir))
        finally:
            if then and state["killed"]:
                then()
            elif unblock_on_failure and not state["killed"]:
                unblock_on_failure()
    state["thread"] = threading.Thread(target=run, daemon=True)
    state["thread"].start()
    return state


def assert_no_partial_files(out_dir: Path) -> None:
    names = [p.name for p in out_dir.iterdir()]
    assert not [n for n in names if n.endswith(".tmp")], names
    for p in out_dir.glob("*.png"):
        assert read_depth_raw(p).shape == (H, W), p  # every output there decodes whole


def assert_complete(out_dir: Path, n: int = N) -> None:
    from rgbd_repair.pipeline.ray_engine import read_manifest, verify_record

    last = read_manifest(out_dir)
    assert sorted(last) == [f"f{i:03d}" for i in range(n)]
    assert all(r["status"] == "ok" and verify_record(out_dir, r) for r in last.values())
    assert sorted(p.name for p in out_dir.glob("*.png")) == [f"f{i:03d}.png" for i in range(n)]


# A Ray test that has not finished by then fails (pytest-timeout's SIGALRM) instead of hanging the suite;
# each run joins the session's cluster (conftest.ray_head) as a job of its own, as a user's command does.
pytestmark = pytest.mark.timeout(420, method="signal")


def test_actor_killed_mid_run_is_restarted_and_its_batch_retried(tmp_path, ray_cluster):
    from rgbd_repair.pipeline.ray_engine import repair_dataset

    rgb_dir, depth_dir, data = make_frames(tmp_path, fifo=BLOCKED)
    out = tmp_path / "out"
    kill = kill_actors_after(out, 3, then=lambda: feed(rgb_dir, data), unblock_on_failure=lambda: feed(rgb_dir, data))
    s = repair_dataset(out, rgb_dir, depth_dir, weights="realtime", workers=2, batch_size=1, address=ray_cluster)
    kill["thread"].join(5)
    assert kill["killed"], "no actor was running when the test meant to kill it"
    assert s.exit_status == 0 and s.written == N and not s.failed, s
    recs = frame_records(out)
    assert sorted(r["frame"] for r in recs) == [f"f{i:03d}" for i in range(N)]  # each frame exactly once
    assert {int(r["worker"].rsplit(":", 1)[1]) for r in recs} - set(kill["killed"])  # a restarted actor worked
    assert_no_partial_files(out)
    assert_complete(out)


def test_actor_killed_without_retries_then_rerun_repairs_exactly_the_missing(tmp_path, ray_cluster, monkeypatch):
    from rgbd_repair.pipeline.ray_engine import read_manifest, repair_dataset

    rgb_dir, depth_dir, data = make_frames(tmp_path, fifo=BLOCKED)
    out = tmp_path / "out"
    kill = kill_actors_after(out, 3, unblock_on_failure=lambda: feed(rgb_dir, data))
    s = repair_dataset(out, rgb_dir, depth_dir, weights="realtime", workers=2, batch_size=1, retries=0,
                       address=ray_cluster)
    assert kill["killed"]
    lost = {f for f, _ in s.failed}
    assert s.exit_status == 1 and BLOCKED in lost and s.written + len(lost) == N, s
    assert all("rerun" in msg for _, msg in s.failed)
    assert_no_partial_files(out)
    first = read_manifest(out)
    assert {f for f, r in first.items() if r["status"] == "failed"} == lost
    unblock(rgb_dir, data)
    # the rerun is a new run on a local Ray of its own (no --address: the run starts one, beside the cluster),
    # even where a cluster that is gone left its address behind (a plain ray.init() would try to join it)
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{free_port()}")
    again = repair_dataset(out, rgb_dir, depth_dir, weights="realtime", workers=2, batch_size=1)
    assert again.exit_status == 0 and again.skipped == N - len(lost) and again.written == len(lost), again
    assert {r["frame"] for r in frame_records(out) if r.get("run") == again.run_id} == lost
    assert_no_partial_files(out)
    assert_complete(out)


def test_bad_frame_reported_and_rerun_redoes_only_what_does_not_verify(tmp_path, ray_cluster):
    from rgbd_repair.pipeline.ray_engine import read_manifest, repair_dataset

    n = 6
    rgb_dir, depth_dir, _ = make_frames(tmp_path, n)
    good = (depth_dir / "f002.png").read_bytes()
    (depth_dir / "f002.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    out = tmp_path / "out"
    s = repair_dataset(out, rgb_dir, depth_dir, weights="realtime", workers=2, batch_size=2, address=ray_cluster)
    assert s.exit_status == 1 and s.written == n - 1 and [f for f, _ in s.failed] == ["f002"]
    rec = read_manifest(out)["f002"]
    assert rec["status"] == "failed" and "f002.png" in rec["error"]
    assert not (out / "f002.png").exists()
    # a tampered output (same size), a deleted one, the bad input fixed, a torn manifest line
    p = out / "f000.png"
    b = bytearray(p.read_bytes())
    b[-20] ^= 0xFF
    p.write_bytes(bytes(b))
    (out / "f001.png").unlink()
    (depth_dir / "f002.png").write_bytes(good)
    with open(out / "rgbd-repair-manifest.jsonl", "a") as fh:
        fh.write('{"frame":"f004","status":"ok","outp')
    again = repair_dataset(out, rgb_dir, depth_dir, weights="realtime", workers=2, batch_size=2, address=ray_cluster)
    assert again.exit_status == 0 and again.skipped == 3 and again.written == 3, again
    assert {r["frame"] for r in frame_records(out) if r.get("run") == again.run_id} == {"f000", "f001", "f002"}
    assert_complete(out, n)


def test_worker_that_cannot_start_stops_the_run_with_its_reason(tmp_path, ray_cluster):
    """Weights every actor fails to load: the run stops at once (no actor is started again and
    again), every frame is a failed record naming the reason, and the run exits 1."""
    from rgbd_repair.pipeline.ray_engine import read_manifest, repair_dataset

    rgb_dir, depth_dir, _ = make_frames(tmp_path, 4)
    bad = tmp_path / "broken.safetensors"
    bad.write_bytes(b"not a weight file")
    t0 = time.time()
    s = repair_dataset(tmp_path / "out", rgb_dir, depth_dir, weights=bad, workers=2, batch_size=1,
                       address=ray_cluster)
    assert s.exit_status == 1 and s.written == 0 and len(s.failed) == 4, s
    assert all("could not start" in msg and "rerun" in msg for _, msg in s.failed), s.failed
    assert {r["status"] for r in read_manifest(tmp_path / "out").values()} == {"failed"}
    assert time.time() - t0 < 120


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "rgbd_repair.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_cli_driver_killed_mid_run_leaves_a_valid_manifest_and_rerun_completes(tmp_path, ray_cluster):
    """The command line joins the test's cluster (--address); its driver is SIGKILLed mid-run; the
    rerun repairs exactly what the manifest does not hold, a corrupt frame gives exit status 1."""
    rgb_dir, depth_dir, data = make_frames(tmp_path, fifo=BLOCKED)
    (depth_dir / "f003.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    out = tmp_path / "out"
    cmd = ("repair", "--rgb-dir", rgb_dir, "--depth-dir", depth_dir, "--out-dir", out, "--weights", "realtime",
           "--quiet", "--engine", "ray", "--address", ray_cluster)
    p = _cli(*cmd)
    try:
        wait_for(lambda: p.poll() is not None or (out / "rgbd-repair-manifest.jsonl").exists()
                 and len(frame_records(out)) >= 3, timeout=150.0, what="3 frames in the manifest")
        assert p.poll() is None, p.communicate()
        os.kill(p.pid, signal.SIGKILL)  # the driver dies: no summary, no end record
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    # the actor blocked on the FIFO belongs to the dead job; Ray ends it
    wait_for(lambda: not actor_pids(), what="the dead job's actors to end")
    recs = frame_records(out)
    before = {r["frame"] for r in recs if r["status"] == "ok"}
    assert len(recs) >= 3 and len(before) < N - 1 and BLOCKED not in before
    assert_no_partial_files(out)
    unblock(rgb_dir, data)
    p = _cli(*cmd)
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 1, stderr
    assert f"{N - 1 - len(before)} of {N} frames written" in stdout, stdout
    assert (f"{len(before)} already complete" in stdout) == bool(before), stdout
    lines = stderr.strip().splitlines()  # folder mode's report of the bad frame, and nothing of Ray's
    assert len(lines) == 3 and lines[0].startswith("skipped f003: ") and lines[1] == "1 failed:", stderr
    assert lines[2].startswith("  f003: ") and "f003.png" in lines[2], stderr
    from rgbd_repair.pipeline.ray_engine import read_manifest, verify_record

    last = read_manifest(out)
    assert sorted(last) == [f"f{i:03d}" for i in range(N)] and last["f003"]["status"] == "failed"
    assert all(verify_record(out, r) for f, r in last.items() if f != "f003")
    assert_no_partial_files(out)


def test_usage_errors_exit_2(tmp_path):
    from rgbd_repair.cli.main import main

    rgb_dir, depth_dir, _ = make_frames(tmp_path, 1)
    assert main(["repair", "--rgb", "a.png", "--depth", "b.png", "--out", "c.png", "--engine", "ray"]) == 2
    assert main(["repair", "--rgb-dir", str(rgb_dir), "--depth-dir", str(depth_dir), "--out-dir", str(tmp_path / "x"),
                 "--address", "localhost:6379"]) == 2
    assert main(["repair", "--rgb-dir", str(rgb_dir), "--depth-dir", str(depth_dir), "--out-dir", str(tmp_path / "x"),
                 "--engine", "ray", "--num-gpus-per-worker", "-1"]) == 2


def test_missing_ray_is_one_line_naming_the_extra(tmp_path):
    rgb_dir, depth_dir, _ = make_frames(tmp_path, 1)
    code = ("import sys; sys.modules['ray'] = None; from rgbd_repair.cli import main; "
            f"sys.exit(main(['repair', '--rgb-dir', {str(rgb_dir)!r}, '--depth-dir', {str(depth_dir)!r}, "
            f"'--out-dir', {str(tmp_path / 'o')!r}, '--engine', 'ray']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert lines[0].startswith("error: ") and "pip install 'rgbd-repair[ray]'" in lines[0]


def test_an_address_without_a_cluster_fails_at_once_and_creates_nothing(tmp_path):
    """No cluster at --address: one line and exit 2 within the connect timeout, no output folder, no
    manifest (ray.init itself waits without end there, deaf to Ctrl-C and SIGTERM)."""
    pytest.importorskip("ray", reason="the Ray tests need the ray extra: pip install rgbd-repair[ray]")
    rgb_dir, depth_dir, _ = make_frames(tmp_path, 1)
    port = free_port()  # nothing listens there
    out = tmp_path / "out"
    for address, pattern in ((f"127.0.0.1:{port}", "no Ray cluster answered within 3 s"),
                             ("not-an-address", "give the head's HOST:PORT")):
        t0 = time.time()
        p = subprocess.run([sys.executable, "-m", "rgbd_repair.cli", "repair", "--rgb-dir", rgb_dir, "--depth-dir",
                            depth_dir, "--out-dir", out, "--engine", "ray", "--address", address, "--connect-timeout",
                            "3"], capture_output=True, text=True, timeout=120)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1 and pattern in lines[0], p.stderr
        assert time.time() - t0 < 60 and not out.exists()


def test_sigterm_stops_a_command_with_nothing_partial(tmp_path):
    """A kill (SIGTERM) mid-run stops folder mode as Ctrl-C does: exit 130, no temporary files left."""
    import signal
    import time

    rgb_dir, depth_dir, _ = make_frames(tmp_path, fifo=BLOCKED)  # the run waits on that frame's colour
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "rgbd_repair.cli", "repair", "--rgb-dir", rgb_dir, "--depth-dir",
                          depth_dir, "--out-dir", out, "--weights", "realtime", "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (out.exists() and any(out.glob("*.png"))):
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "interrupted" in err, err
    assert not [q for q in out.iterdir() if q.name.startswith(".")], list(out.iterdir())
