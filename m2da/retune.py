"""`m2da-retune`: a copy of a checkpoint with its controller or tracker settings changed.

    m2da-retune checkpoints/m2da_lite.safetensors --set controller.light_stop_distance=6.5 \\
        --out tuned.safetensors      # --out may be the checkpoint itself

A service runs the controller its checkpoint stores (the one of its shipping day, with the
thresholds chosen on validation frames); fields added to the code since take today's
defaults. This changes stored fields without retraining (`checkpoint.reconfigure`): same
weights, a new digest, and the change recorded in the metadata the service reports.
"""

from __future__ import annotations

import argparse
import json
import sys

from .checkpoint import RECONFIGURED_KEY, CheckpointError, digest, read_metadata, reconfigure


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="m2da-retune", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--set", nargs="+", required=True, metavar="SECTION.FIELD=VALUE", dest="settings",
                        help="e.g. controller.light_stop_distance=6.5 (sections: tracker, controller)")
    parser.add_argument("--out", required=True, help="where to write the copy (may be the checkpoint itself)")
    args = parser.parse_args(argv)
    try:
        out = reconfigure(args.checkpoint, args.out, *args.settings)
    except CheckpointError as exc:
        print(f"m2da-retune: {exc}", file=sys.stderr)
        return 2
    change = json.loads(read_metadata(out)[RECONFIGURED_KEY])[-1]
    print(f"{out}: digest {digest(out)[:12]}, from {change['from'][:12]} with {' '.join(change['settings'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
