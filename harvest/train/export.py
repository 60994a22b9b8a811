"""Export a training checkpoint (``<out>/checkpoint.pt``) to the two ONNX graphs.

    python -m harvest.train.export runs/tpmv2/checkpoint.pt --out runs/tpmv2_epoch3

Lets a long run be evaluated (or shipped) from any finished epoch while it goes on.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def export_checkpoint(checkpoint: Path, out_dir: Path) -> Path:
    """ONNX graphs of ``checkpoint`` in ``out_dir``; returns the RPN path."""
    import torch

    from harvest.train.net import KPN, RPN
    from harvest.train.report import export_onnx

    st = torch.load(checkpoint, weights_only=False, map_location="cpu")
    cfg = st["config"]
    rpn, kpn = RPN(cfg["rpn_width"]), KPN(cfg["kpn_width"], cfg["kfp"])
    rpn.load_state_dict(st["rpn"])
    kpn.load_state_dict(st["kpn"])
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return export_onnx(rpn, kpn, Path(out_dir))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    print(export_checkpoint(a.checkpoint, a.out))


if __name__ == "__main__":
    main()
