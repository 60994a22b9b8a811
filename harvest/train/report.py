"""ONNX export of the two stages and the Fig. 6-style loss curve."""

from __future__ import annotations

from pathlib import Path

from harvest.perception import tpmv2_codec as C


def export_onnx(rpn, kpn, out_dir: Path) -> Path:
    """Write ``tpmv2_rpn.onnx`` and ``tpmv2_kpn.onnx`` (fp32, opset 17) and return the RPN path."""
    import torch

    from harvest.train.net import KPN_OUTPUTS, RPN_OUTPUTS, KPNExport, RPNExport

    rpn, kpn = rpn.cpu().float().eval().to(memory_format=torch.contiguous_format), kpn.cpu().float().eval()
    kpn = kpn.to(memory_format=torch.contiguous_format)
    out_dir = Path(out_dir)
    rpn_path, kpn_path = out_dir / "tpmv2_rpn.onnx", out_dir / "tpmv2_kpn.onnx"
    with torch.no_grad():
        torch.onnx.export(
            RPNExport(rpn),
            (torch.zeros(1, 6, C.S, C.S),),
            str(rpn_path),
            opset_version=17,
            dynamo=False,
            input_names=["image"],
            output_names=list(RPN_OUTPUTS),
        )
        torch.onnx.export(
            KPNExport(kpn),
            (torch.zeros(2, C.RAW_C, C.P, C.P), torch.zeros(2, C.FEAT_C, C.PF, C.PF)),
            str(kpn_path),
            opset_version=17,
            dynamo=False,
            input_names=["raw", "feat"],
            output_names=list(KPN_OUTPUTS),
            dynamic_axes={n: {0: "n"} for n in ("raw", "feat", *KPN_OUTPUTS)},
        )
    return rpn_path


def plot_history(history: list[dict], path: Path) -> Path:
    """Loss per epoch (box, 3D box delta, keypoint, total; train solid, validation dashed) with
    the three phases shaded, like the paper's Fig. 6."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for key, colour in (("box", "tab:blue"), ("delta", "tab:green"), ("kpt", "tab:red"), ("total", "black")):
        ax.plot(ep, [h[key] for h in history], color=colour, label=f"train {key}")
        if key != "total":
            ax.plot(ep, [h["val"][key] for h in history], color=colour, ls="--", label=f"val {key}")
    for ph, shade in ((1, "#f2f2ff"), (2, "#f2fff2"), (3, "#fff2f2")):
        xs = [h["epoch"] for h in history if h["phase"] == ph]
        if xs:
            ax.axvspan(min(xs) - 0.5, max(xs) + 0.5, color=shade, zorder=0)
            ax.text(
                (min(xs) + max(xs)) / 2,
                0.98,
                f"phase {ph}",
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8,
            )
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (unweighted sums)")
    ax.set_title("TPMv2 training loss")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
