"""Copy trained weights into the package and record them in the weights registry.

    python tools/ship_weights.py --name default --version 1 \
        --file completion=runs/completion/best.safetensors --file sr_x4=runs/sr_x4/best.safetensors \
        --description "..." --training docs/training_default.json [--metrics eval.json] \
        [--refiner '{"window": 9}'] [--settings '{"completion_scale": 1}'] [--source sources.json]

Each file's safetensors metadata already holds its architecture and arguments; the registry adds
sha256, size, the training summary and measured metrics (see rgbd_repair.nn.weights). A file that
already lies in the package's weights folder (another set's) is referenced, not copied, and a
file given for several modules (GuidedSR serves sr_x2, sr_x4 and sr_x8) is copied once;
``sr_x4_corner`` and the like name a network for corner-grid input (rgbd_repair.nn.weights.sr_key).
``--refiner`` and ``--settings`` are the Refiner's and the Repairer's arguments for this set.
``--source`` is a JSON file mapping a module to where its file came from (``config``, ``step``,
``run`` and the ``chain`` of runs from scratch, as in the registry); a module without one keeps
the source of the set's previous entry where its file is unchanged (same sha256).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from rgbd_repair.nn.weights import WEIGHTS_DIR, _REGISTRY, parse_sr_key, read_metadata, sha256_of


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--name", required=True)
    ap.add_argument("--version", required=True)
    ap.add_argument("--description", required=True)
    ap.add_argument("--file", action="append", required=True, help="module=path (completion, sr_x4, ...)")
    ap.add_argument("--training", help="JSON file with the training summary")
    ap.add_argument("--metrics", help="JSON file with measured metrics")
    ap.add_argument("--refiner", default="{}", help="JSON: Refiner arguments (window, sigma_space, sigma_range)")
    ap.add_argument("--settings", default="{}", help="JSON: Repairer arguments (completion_scale)")
    ap.add_argument("--source", help="JSON file: module -> {config, step, run, chain} (where each file came from)")
    a = ap.parse_args()
    WEIGHTS_DIR.mkdir(exist_ok=True)
    reg = json.loads(_REGISTRY.read_text()) if _REGISTRY.exists() else {}
    sources = json.loads(Path(a.source).read_text()) if a.source else {}
    before = reg.get(a.name, {}).get("files", {})
    files = {}
    copied: dict[Path, Path] = {}
    for spec in a.file:
        module, src = spec.split("=", 1)
        meta = read_metadata(src)
        if Path(src).resolve().parent == WEIGHTS_DIR.resolve():
            dest = Path(src).resolve()
        elif Path(src).resolve() in copied:  # one file serving several modules (GuidedSR: every scale)
            dest = copied[Path(src).resolve()]
        else:
            name = meta["arch"] if meta["arch"] in ("sr_guided", "completion_guided") else module
            name += "_corner" if (parse_sr_key(module) or (0, ""))[1] == "corner" else ""  # corner-grid input
            dest = WEIGHTS_DIR / f"{a.name}_{name}.safetensors"
            shutil.copyfile(src, dest)
            copied[Path(src).resolve()] = dest
        sha = sha256_of(dest)
        source = sources.get(module) or (before.get(module, {}).get("source") if before.get(module, {}).get("sha256") == sha else None)
        if not source:
            print(f"warning: no source recorded for {module}; pass --source (config, step, run, chain)")
        files[module] = {"filename": dest.name, "arch": meta["arch"], "arch_args": meta["arch_args"],
                         "sha256": sha, "size_bytes": dest.stat().st_size, **({"source": source} if source else {}),
                         "metrics": meta["metrics"]}
    reg[a.name] = {"version": a.version, "description": a.description, "files": files,
                   "refiner": json.loads(a.refiner), "settings": json.loads(a.settings),
                   "training": json.loads(Path(a.training).read_text()) if a.training else {},
                   "metrics": json.loads(Path(a.metrics).read_text()) if a.metrics else {}}
    _REGISTRY.write_text(json.dumps(reg, indent=2) + "\n")
    print(f"registered {a.name} v{a.version}: {', '.join(files)}")


if __name__ == "__main__":
    main()
