"""Write runs/<run>/summary.json for each finished run: what a reader needs without the log.

    python tools/run_summary.py [runs/sr_guided ...]     (default: every folder under runs/ with a log)

From the run's ``log.jsonl`` (the ``kind: val`` rows): the steps trained, the wall time, the
validation metric at the first, best and last validation, and, from the weights registry, which
shipped file came from which of its steps. A finished run keeps its config, log and this summary;
its checkpoint is not committed (a run still to be resumed is named in runs/RESUME).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the validation metric each kind of run is chosen on (lower is better), first found wins
METRICS = ("ratio_to_telea", "ratio_to_bicubic", "hidden_rmse", "rmse_cm")


def shipped_from(run: str) -> list[dict]:
    reg = json.loads((ROOT / "src/rgbd_repair/weights/registry.json").read_text())
    out = []
    for name, entry in reg.items():
        for module, f in entry["files"].items():
            for link in f.get("source", {}).get("chain", []):
                if link["run"] == run:
                    item = {"step": link["step"], "file": f["filename"], "set": f"{name} v{entry['version']}",
                            "as": "the shipped file" if link is f["source"]["chain"][-1] else "a start of its chain"}
                    if item not in out:
                        out.append(item)
    return out


def summarise(folder: Path) -> dict:
    rows = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines() if line.strip()]
    val = [r for r in rows if r.get("kind") == "val"]
    train = [r for r in rows if r.get("kind") == "train"]
    metric = next((m for m in METRICS if val and m in val[-1]), None)
    pick = lambda r: {"step": r["step"], metric: r[metric]} if metric else {"step": r["step"]}  # noqa: E731
    run = str(folder.relative_to(ROOT))
    s = {"run": run, "config": f"{run}/config.json",
         "steps_trained": max([r["step"] for r in rows if "step" in r], default=0),
         "wall_time_min": round(max([r.get("elapsed_s", 0.0) for r in rows], default=0.0) / 60.0, 1),
         "train_rows": len(train), "validations": len(val), "metric": metric}
    if val and metric:
        s["first"] = pick(val[0])
        s["best"] = pick(min(val, key=lambda r: r[metric]))
        s["last"] = pick(val[-1])
    s["used_by"] = shipped_from(run)
    s["checkpoint"] = "kept: to be resumed" if (folder / "checkpoint.pt").is_file() and run in _to_resume() else \
        "not committed (finished run)"
    return s


def _to_resume() -> set[str]:
    f = ROOT / "runs" / "RESUME"
    return set(f.read_text().split()) if f.is_file() else set()


def main(argv: list[str]) -> None:
    folders = [Path(a).resolve() for a in argv] or sorted(p.parent for p in (ROOT / "runs").glob("*/log.jsonl"))
    for folder in folders:
        if not (folder / "config.json").is_file():
            print(f"skipped {folder.name}: no config.json")
            continue
        (folder / "summary.json").write_text(json.dumps(summarise(folder), indent=2) + "\n")
        print(f"{folder.relative_to(ROOT)}/summary.json")


if __name__ == "__main__":
    main(sys.argv[1:])
