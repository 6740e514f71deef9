"""A weight folder from a shipped set with extra or replaced files, to measure a network before it ships.

    python tools/weight_folder.py --set default --file mixer=runs/mixer_default/best.safetensors --out FOLDER
        [--drop error_head]

The set's files from the package (each module's file once), the given ``--file`` s (module=path:
``mixer``, ``completion``, ``error_head``, ``sr_x4`` ...; the module decides the file's name,
``<set>_<module>.safetensors``, replacing the set's file of that module), the set's settings
(without its per-camera bound calibration, which belongs to the files it was measured on) and its
refiner in ``settings.json``. A folder with a ``mixer`` runs the mixing stage; its error outputs
then replace the error head's, so ``--drop error_head`` is implied there. The result is what
``--weights FOLDER`` reads (``rgbd-repair evaluate``, ``repair``, ``tools/calibrate_bounds.py``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from rgbd_repair.nn.weights import WEIGHTS_DIR, _REGISTRY


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", required=True, help="a shipped weight set (default, realtime, paper)")
    ap.add_argument("--file", action="append", default=[], help="module=path (repeatable)")
    ap.add_argument("--drop", action="append", default=[], help="a module of the set to leave out (repeatable)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    reg = json.loads(Path(_REGISTRY).read_text())
    if a.set not in reg:
        sys.exit(f"error: unknown weight set {a.set!r}; one of {', '.join(reg)}")
    given = dict(f.split("=", 1) for f in a.file)
    drop = set(a.drop) | ({"error_head"} if "mixer" in given else set())
    out = Path(a.out)
    if out.exists() and any(out.iterdir()):
        sys.exit(f"error: {out} is not empty; choose another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    entry = reg[a.set]
    for module, f in entry["files"].items():
        if module not in drop and module not in given and not (out / f["filename"]).exists():
            shutil.copy(Path(WEIGHTS_DIR) / f["filename"], out / f["filename"])
    for module, path in given.items():
        shutil.copy(path, out / f"{a.set}_{module}.safetensors")
    settings = {k: v for k, v in entry.get("settings", {}).items() if k != "bound_calibration"}
    if entry.get("refiner"):
        settings["refiner"] = entry["refiner"]
    (out / "settings.json").write_text(json.dumps(settings, indent=2) + "\n")
    print(out, sorted(p.name for p in out.iterdir()))


if __name__ == "__main__":
    main()
