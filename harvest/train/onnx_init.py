"""Start training from shipped ONNX graphs: their weights into the torch RPN and KPN.

The export folds every BatchNorm into the convolution before it, so the torch side gets the
folded kernel and a BatchNorm that is the identity (running mean 0, variance 1 - eps, scale 1)
holding the folded bias. Such a BatchNorm must stay in eval mode while fine-tuning (frozen
statistics, as detectors are fine-tuned): ``freeze_batchnorm``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.errors import ConfigError


def _onnx_layers(path: Path) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """(weight, bias) of every Conv and Gemm node, in graph (execution) order."""
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    init = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    out: list[tuple[np.ndarray, np.ndarray | None]] = []
    for node in graph.node:
        if node.op_type not in ("Conv", "Gemm"):
            continue
        w = init[node.input[1]]
        if node.op_type == "Gemm" and not any(a.name == "transB" and a.i == 1 for a in node.attribute):
            w = w.T
        b = init[node.input[2]] if len(node.input) > 2 and node.input[2] in init else None
        out.append((w, b))
    return out


def _execution_order(torch, module, inputs) -> list:
    """Conv2d and Linear submodules in the order a forward pass runs them."""
    seen: list = []
    hooks = [m.register_forward_hook(lambda mod, *_: seen.append(mod))
             for m in module.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    with torch.no_grad():
        module.eval()(*inputs)
    for h in hooks:
        h.remove()
    return seen


def _following_batchnorm(torch, module) -> dict:
    """Conv2d -> the BatchNorm2d right after it in a Sequential."""
    pairs = {}
    for seq in module.modules():
        if isinstance(seq, torch.nn.Sequential):
            kids = list(seq)
            for a, b in zip(kids, kids[1:]):
                if isinstance(a, torch.nn.Conv2d) and isinstance(b, torch.nn.BatchNorm2d):
                    pairs[a] = b
    return pairs


def load_onnx_into(module, onnx_path: Path, inputs: tuple) -> None:
    """Copy the ONNX graph's weights into ``module`` (an RPN or KPN of the same widths)."""
    import torch

    layers = _onnx_layers(onnx_path)
    mods = _execution_order(torch, module, inputs)
    if len(layers) != len(mods):
        raise ConfigError(f"'{onnx_path}' has {len(layers)} conv/linear layers, the network {len(mods)} "
                          "(other widths?)", field="init")
    bns = _following_batchnorm(torch, module)
    with torch.no_grad():
        for m, (w, b) in zip(mods, layers):
            if tuple(m.weight.shape) != w.shape:
                raise ConfigError(f"'{onnx_path}': layer shape {w.shape} where the network has "
                                  f"{tuple(m.weight.shape)} (other widths?)", field="init")
            m.weight.copy_(torch.from_numpy(np.array(w, np.float32)))
            bias = torch.from_numpy(np.array(b, np.float32)) if b is not None else torch.zeros(w.shape[0])
            bn = bns.get(m)
            if bn is not None:
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
                bn.weight.fill_(1.0)
                bn.bias.copy_(bias)
            elif m.bias is not None:
                m.bias.copy_(bias)


def load_onnx_pair(rpn, kpn, rpn_path: Path) -> None:
    """Both networks from ``rpn_path`` and its twin ``tpmv2_kpn.onnx`` beside it."""
    import torch

    from harvest.perception import tpmv2_codec as C

    rpn_path = Path(rpn_path)
    kpn_path = rpn_path.with_name(rpn_path.name.replace("rpn", "kpn"))
    if not kpn_path.is_file():
        raise ConfigError(f"no KPN graph '{kpn_path}' beside '{rpn_path}'", field="init")
    load_onnx_into(rpn, rpn_path, (torch.zeros(1, 6, C.S, C.S),))
    load_onnx_into(kpn, kpn_path, (torch.zeros(2, C.RAW_C, C.P, C.P), torch.zeros(2, C.FEAT_C, C.PF, C.PF)))


def freeze_batchnorm(*modules) -> None:
    """Every BatchNorm in ``modules`` back to eval mode (call after ``.train()``)."""
    import torch

    for module in modules:
        for m in module.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.eval()
