"""Training curves of a run folder's log.jsonl as a PNG, for the model cards.

    python tools/plot_training.py runs/sr_guided/log.jsonl docs/figures/training_sr_guided.png

Top: the training loss (a running median over 20 logged steps) and the learning rate. Bottom:
every validation metric that ends in ``_rmse_cm`` / ``_rmse_m`` (or ``hidden_rmse``), with its
bicubic / Telea value dashed where the log has it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("out")
    ap.add_argument("--title", default=None)
    a = ap.parse_args()
    rows = [json.loads(ln) for ln in Path(a.log).read_text().splitlines() if ln.strip()]
    train = [r for r in rows if r["kind"] == "train"]
    val = [r for r in rows if r["kind"] == "val"]
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 7), dpi=110)
    steps = np.array([r["step"] for r in train])
    loss = np.array([r["loss"] for r in train])
    k = 20
    smooth = np.array([np.median(loss[max(0, i - k + 1) : i + 1]) for i in range(len(loss))])
    ax0.plot(steps, loss, color="0.8", linewidth=0.6, label="loss")
    ax0.plot(steps, smooth, color="C0", label=f"running median ({k} logs)")
    ax0.set_yscale("log")
    ax0.set_xlabel("step")
    ax0.set_ylabel("training loss")
    ax0b = ax0.twinx()
    ax0b.plot(steps, [r["lr"] for r in train], color="C3", linewidth=0.8, label="learning rate")
    ax0b.set_ylabel("learning rate", color="C3")
    ax0.legend(loc="upper right", fontsize=7)
    vs = [r["step"] for r in val]
    keys = [k for k in (val[0] if val else {}) if k.endswith(("_rmse_cm", "_rmse_m")) or k == "hidden_rmse"]
    for i, key in enumerate(keys):
        ax1.plot(vs, [r[key] for r in val], marker="o", color=f"C{i}", label=key)
        ref = key.replace("_rmse_cm", "_bicubic_cm").replace("_rmse_m", "_telea_m")
        if ref != key and ref in val[0]:
            ax1.axhline(val[0][ref], color=f"C{i}", linestyle="--", linewidth=0.8, label=ref)
    ax1.set_xlabel("step")
    ax1.set_ylabel("validation RMSE")
    ax1.legend(fontsize=7, ncol=2)
    fig.suptitle(a.title or Path(a.log).parent.name)
    fig.tight_layout()
    fig.savefig(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
