"""``harvest train``: the three-phase TPMv2 training loop, checkpoints, loss curve, ONNX export."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import ConfigError, MissingDependencyError
from harvest.perception import tpmv2_codec as C
from harvest.train.train_config import PHASE_WEIGHTS, TrainConfig, phase_of


def _torch():
    try:
        import torch
    except ImportError:
        raise MissingDependencyError("torch", "train") from None
    return torch


def train(config: TrainConfig, out_dir: Path, resume: bool = False) -> Path:
    """Train on rendered generator frames; return the exported RPN graph ``<out>/tpmv2_rpn.onnx``
    (its KPN twin is ``tpmv2_kpn.onnx``). ``resume`` continues from ``<out>/checkpoint.pt``."""
    torch = _torch()
    from tqdm import tqdm

    from harvest.train.augment import augment_batch
    from harvest.train.data import build_cache, load_cache
    from harvest.train.losses import BOX_TERMS, KPT_TERMS, kpn_loss, rpn_loss
    from harvest.train.net import KPN, RPN

    out_dir = Path(out_dir)
    ckpt = out_dir / "checkpoint.pt"
    resuming = resume and ckpt.exists()
    from_onnx = config.init.endswith(".onnx")
    if config.init and not resuming and not Path(config.init).is_file():  # before rendering or loading data
        raise ConfigError(f"no checkpoint at '{config.init}'", field="init")
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    cache = Path(config.cache) if config.cache else out_dir / "train_cache.npz"
    if not cache.exists():
        rc = None
        if config.render:
            from dataclasses import replace

            from harvest.scene.render_config import load_render_config

            rc = replace(load_render_config(), **dict[str, Any](config.render))
            rc.validate()
        build_cache(cache, list(range(*config.train_seeds)), workers=config.render_workers, split=config.train_split,
                    render_config=rc)
    val_cache = out_dir / "val_cache.npz"
    if not val_cache.exists():  # held-out parameter regions: a generalisation check
        build_cache(val_cache, list(range(*config.val_seeds)), workers=config.render_workers, split=config.val_split)
    data, val = load_cache(cache), load_cache(val_cache)
    tensors = {k: torch.from_numpy(v) for k, v in data.items()}
    vtensors = {k: torch.from_numpy(v) for k, v in val.items()}

    dev = torch.device(config.device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("CUDA is not available on this machine (use device: cpu)", field="device")
    rpn, kpn = RPN(config.rpn_width).to(dev), KPN(config.kpn_width, config.kfp).to(dev)
    if config.bf16:
        # torch's stubs lack Module.to's memory_format keyword
        rpn = rpn.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        kpn = kpn.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    params = list(rpn.parameters()) + list(kpn.parameters())
    opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    n = len(data["rgb"])
    steps_per_epoch = max(n // config.batch, 1)
    total = steps_per_epoch * config.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / 200) * 0.5 * (1 + math.cos(math.pi * min(s / total, 1.0)))
    )
    history: list[dict] = []
    start, elapsed = 0, 0.0
    weights = ckpt if resuming else (Path(config.init) if config.init and not from_onnx else None)
    if from_onnx and not resuming:  # fine-tuning shipped graphs: BN folded, so frozen below
        from harvest.train.onnx_init import load_onnx_pair

        load_onnx_pair(rpn, kpn, Path(config.init))
    if weights is not None:
        st = torch.load(weights, weights_only=False, map_location=dev)
        rpn.load_state_dict(st["rpn"])
        kpn.load_state_dict(st["kpn"])
    if resuming:
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        history, start, elapsed = st["history"], st["epoch"] + 1, st["elapsed"]
    for epoch in range(start, config.epochs):
        t0 = time.time()
        phase = phase_of(epoch, config)
        w_box, w_delta, w_kpt = PHASE_WEIGHTS[phase]
        frozen = phase == 2  # paper: RPN frozen in phase 3 to keep its box prediction
        rpn.train(not frozen)
        kpn.train()
        if from_onnx:
            from harvest.train.onnx_init import freeze_batchnorm

            freeze_batchnorm(rpn, kpn)
        for p in rpn.parameters():
            p.requires_grad_(not frozen)
        order = np.random.default_rng([config.seed, epoch]).permutation(n)
        sums: dict[str, float] = {}
        bar = tqdm(
            range(steps_per_epoch), desc=f"epoch {epoch + 1}/{config.epochs} phase {phase + 1}", leave=False
        )
        for step in bar:
            g = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch * 10_007 + step)
            frames = torch.from_numpy(order[step * config.batch : (step + 1) * config.batch])
            terms = _step(
                torch, rpn, kpn, tensors, frames, config, g, augment_batch, rpn_loss, kpn_loss, frozen
            )
            box = sum(terms[k] for k in BOX_TERMS)
            kpt = sum(terms[k] for k in KPT_TERMS)
            loss = w_box * box + w_delta * terms["delta"] + w_kpt * kpt
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 5.0)
            opt.step()
            sched.step()
            for k, v in {**terms, "box": box, "kpt": kpt, "total": loss}.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            bar.set_postfix(loss=f"{sums['total'] / (step + 1):.3f}")
        rec: dict[str, Any] = {k: v / steps_per_epoch for k, v in sums.items()}
        rec.update(epoch=epoch + 1, phase=phase + 1, seconds=time.time() - t0)
        rec["val"] = _validate(torch, rpn, kpn, vtensors, config, rpn_loss, kpn_loss)
        elapsed += rec["seconds"]
        history.append(rec)
        print(
            json.dumps(
                {k: round(v, 4) if isinstance(v, float) else v for k, v in rec.items() if k != "val"}
                | {"val_" + k: round(v, 4) for k, v in rec["val"].items()}
            ),
            flush=True,
        )
        torch.save(
            {
                "rpn": rpn.state_dict(),
                "kpn": kpn.state_dict(),
                "opt": opt.state_dict(),
                "sched": sched.state_dict(),
                "history": history,
                "epoch": epoch,
                "elapsed": elapsed,
                "config": config.__dict__,
            },
            ckpt.with_suffix(".tmp"),
        )
        ckpt.with_suffix(".tmp").replace(ckpt)
    (out_dir / "history.json").write_text(json.dumps({"elapsed_s": elapsed, "epochs": history}, indent=1))
    from harvest.train.report import export_onnx, plot_history

    plot_history(history, out_dir / "loss_curve.png")
    return export_onnx(rpn, kpn, out_dir)


# 11 parameters: the training loop's state, passed to a module-level step so that validation reuses it
def _step(torch, rpn, kpn, t, frames, cfg, g, augment_batch, rpn_loss, kpn_loss, frozen):
    x, raw, sel_frame, tgt, boxes = augment_batch(torch, t, frames, cfg, g)
    dev = torch.device(cfg.device)
    if dev.type != "cpu":  # batches are built on the CPU from the cache, then moved
        x, raw, sel_frame, tgt, boxes = (v.to(dev, non_blocking=True) for v in (x, raw, sel_frame, tgt, boxes))
    ctx = torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.bf16)
    if cfg.bf16:
        x, raw = (
            x.contiguous(memory_format=torch.channels_last),
            raw.contiguous(memory_format=torch.channels_last),
        )
    with ctx:
        if frozen:
            with torch.no_grad():
                r_out = rpn(x)
        else:
            r_out = rpn(x)
        grid = feat_grid_torch(torch, tgt[:, :3])
        feat = torch.nn.functional.grid_sample(
            r_out[4].float()[sel_frame], grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )
        k_out = kpn(raw, feat)
    terms = rpn_loss(r_out, boxes, x[:, 3].float())
    terms.update(kpn_loss(k_out, tgt))
    return terms


def feat_grid_torch(torch, sq):
    """(N, 3) squares -> (N, PF, PF, 2) grids; the batched twin of ``tpmv2_codec.feat_grid``."""
    t = (torch.arange(C.PF, dtype=torch.float32) + 0.5) / C.PF
    us = sq[:, :1] + t[None] * sq[:, 2:3] - sq[:, 2:3] / 2
    vs = sq[:, 1:2] + t[None] * sq[:, 2:3] - sq[:, 2:3] / 2
    gx, gy = us / C.CELL * 2 / C.G - 1, vs / C.CELL * 2 / C.G - 1
    return torch.stack([gx[:, None, :].expand(-1, C.PF, -1), gy[:, :, None].expand(-1, -1, C.PF)], -1)


def _validate(torch, rpn, kpn, t, cfg, rpn_loss, kpn_loss) -> dict[str, float]:
    from harvest.train.losses import BOX_TERMS, KPT_TERMS

    rpn.eval()
    kpn.eval()
    frames = torch.arange(len(t["rgb"]))
    sums: dict[str, float] = {}
    with torch.no_grad():
        for i in range(0, len(frames), cfg.batch):
            g = torch.Generator().manual_seed(i)
            terms = _eval_step(torch, rpn, kpn, t, frames[i : i + cfg.batch], cfg, g)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v) * len(frames[i : i + cfg.batch])
    out = {k: v / len(frames) for k, v in sums.items()}
    return {
        "box": sum(out[k] for k in BOX_TERMS),
        "kpt": sum(out[k] for k in KPT_TERMS),
        "delta": out["delta"],
        "kpt3d": out["kpt3d"],
    }


def _eval_step(torch, rpn, kpn, t, frames, cfg, g):
    from dataclasses import replace

    from harvest.train.augment import augment_batch
    from harvest.train.losses import kpn_loss, rpn_loss

    clean = replace(cfg, aug_color=0.0, aug_depth=0.0, aug_style=0.0, max_patches=10_000)
    return _step(torch, rpn, kpn, t, frames, clean, g, augment_batch, rpn_loss, kpn_loss, True)
