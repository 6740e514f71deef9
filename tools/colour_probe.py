"""What the colour input is worth to a completion network: run an `rgbd-repair` command with every
completion network's colour replaced by a constant grey (`grey`: no colour information at all), or
with the mean of its estimates with and without colour (`mean`); everything else, the classical
fills included, runs as the command says. A probe for docs/RESULTS.md ("What colour adds across
cameras"), not a Repairer option:

    python tools/colour_probe.py grey evaluate --task completion --protocol unseen --data ../shared/data \\
        --limit 8 --weights default --fold-weights tof_stereo=... --fold-weights structured_light=... --out eval/grey
"""

from __future__ import annotations

import sys

import numpy as np

from rgbd_repair.pipeline import stages

MODES = ("grey", "mean")


def main() -> int:
    if len(sys.argv) < 3 or sys.argv[1] not in MODES:
        print(f"usage: python tools/colour_probe.py {{{','.join(MODES)}}} RGBD-REPAIR-COMMAND [ARGS...]", file=sys.stderr)
        return 2
    mode, own = sys.argv[1], stages.Completion.__call__

    def probed(self, depth, rgb):
        grey = own(self, depth, np.full_like(rgb, 128))
        if mode == "grey":
            return grey
        fill = own(self, depth, rgb)
        fill.depth = (0.5 * (fill.depth + grey.depth)).astype(np.float32)
        return fill

    stages.Completion.__call__ = probed
    from rgbd_repair.cli.main import main as cli

    sys.argv = ["rgbd-repair", *sys.argv[2:]]
    return cli()


if __name__ == "__main__":
    sys.exit(main())
