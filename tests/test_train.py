"""Training: the torch network, targets/losses, ZCF consistency with inference, and a tiny
end-to-end run (render -> train -> checkpoint/resume -> ONNX that matches torch).

Everything but the dependency check skips without torch (CI installs no torch)."""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
import pytest

from harvest.errors import ConfigError, MissingDependencyError
from harvest.train import TrainConfig, train
from harvest.types import D435I, KEYPOINT_NAMES, Bunch, Frame, Labels


def test_missing_torch_raises(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(MissingDependencyError, match=r"\[train\]"):
        train(TrainConfig(), tmp_path)


torch = pytest.importorskip("torch", reason="torch is the optional [train] extra (pip install torch==2.13.0)")

from harvest.perception import tpmv2_codec as C  # noqa: E402
from harvest.train.augment import augment_batch  # noqa: E402
from harvest.train.data import encode_frame, load_cache, save_cache  # noqa: E402
from harvest.train.losses import kpn_loss, rpn_loss  # noqa: E402
from harvest.train.net import KPN, RPN  # noqa: E402
from harvest.train.train import _step, feat_grid_torch  # noqa: E402


def toy_frame(seed: int) -> Frame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 0.8, (480, 640)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0  # sensor holes
    c = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.6])
    k3 = {n: c + rng.normal(0, 0.04, 3) for n in KEYPOINT_NAMES}
    k2 = {n: D435I.project(p) for n, p in k3.items()}
    p2, p3 = np.array(list(k2.values())), np.array(list(k3.values()))
    b = Bunch(
        np.r_[(p2.min(0) + p2.max(0)) / 2, np.ptp(p2, 0)],
        np.r_[(p3.min(0) + p3.max(0)) / 2, np.ptp(p3, 0)],
        k2,
        k3,
        {n: "visible" for n in k2},
        {n: 0.02 for n in KEYPOINT_NAMES[5:]},
    )
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    return Frame(rgb, depth, D435I, np.eye(4), Labels((b,)))


@pytest.fixture(scope="module")
def toy_cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("cache") / "toy.npz"
    save_cache(path, [encode_frame(toy_frame(s), np.random.default_rng(s)) for s in range(4)])
    return {k: torch.from_numpy(v) for k, v in load_cache(path).items()}


def test_network_shapes():
    rpn, kpn = RPN(48).eval(), KPN(64).eval()
    hm, off, wh, box3d, feat = rpn(torch.zeros(2, 6, C.S, C.S))
    assert (
        hm.shape == (2, 1, C.G, C.G)
        and box3d.shape == (2, 6, C.G, C.G)
        and feat.shape == (2, C.FEAT_C, C.G, C.G)
    )
    out = kpn(torch.zeros(3, C.RAW_C, C.P, C.P), torch.zeros(3, C.FEAT_C, C.PF, C.PF))
    assert [tuple(o.shape[1:]) for o in out] == [
        (6, 32, 32),
        (12, 32, 32),
        (18, 32, 32),
        (6, 32, 32),
        (2, 32, 32),
        (6,),
        (len(C.SEG_CLASSES), 32, 32),
    ]


def test_zcf_crop_matches_inference():
    """The training crop (grid_sample) and the numpy crop used with onnxruntime agree."""
    rng = np.random.default_rng(1)
    feat = rng.random((C.FEAT_C, C.G, C.G)).astype(np.float32)
    for sq in (np.array([320.0, 240.0, 150.0]), np.array([10.0, 470.0, 90.0])):
        grid = feat_grid_torch(torch, torch.tensor(sq[None], dtype=torch.float32))
        ref = torch.nn.functional.grid_sample(torch.from_numpy(feat)[None], grid, align_corners=False)[0]
        assert np.allclose(C.feat_patch(feat, sq), ref.numpy(), atol=1e-5)


def test_reference_depth_matches_inference():
    from harvest.train.losses import ref_depths

    rng = np.random.default_rng(2)
    d = rng.uniform(0.3, 2.0, (1, C.S, C.S)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = 0
    d[0, :40, :40] = 0  # a cell with no depth nearby falls back to Z_REF
    cells = torch.tensor([[[0, 0], [10, 20], [47, 47], [3, 30]]], dtype=torch.float32)
    got = ref_depths(torch.from_numpy(d), cells, torch.ones(1, 4))
    ref = [C.ref_depth(d[0], int(r), int(c)) for c, r in cells[0].tolist()]
    assert np.allclose(got[0].numpy(), ref) and ref[0] == C.Z_REF


def test_targets_encode_keypoints(toy_cache):
    tgt = toy_cache["p_tgt"]
    k = tgt[:, 9 : 9 + 8 * 11].reshape(-1, 11, 8)
    assert len(tgt) == 4 * 2  # one bunch x JITTERS per frame
    assert torch.all(k[..., 0] == 1)  # every keypoint inside its jittered patch
    assert torch.all((k[..., 1:3] >= 0) & (k[..., 1:3] < C.PG))


def test_losses_finite_and_decrease(toy_cache):
    torch.manual_seed(0)
    rpn, kpn = RPN(32), KPN(32)
    opt = torch.optim.AdamW(list(rpn.parameters()) + list(kpn.parameters()), lr=3e-3)
    cfg = TrainConfig(bf16=False, aug_color=0.0, aug_depth=0.0)
    frames = torch.arange(4)
    losses = []
    for i in range(25):
        terms = _step(
            torch,
            rpn,
            kpn,
            toy_cache,
            frames,
            cfg,
            torch.Generator().manual_seed(i),
            augment_batch,
            rpn_loss,
            kpn_loss,
            False,
        )
        assert all(torch.isfinite(v) for v in terms.values())
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])


def test_augmentation_keeps_shapes_and_ranges(toy_cache):
    cfg = TrainConfig()
    x, raw, local, tgt, boxes = augment_batch(
        torch, toy_cache, torch.tensor([3, 1]), cfg, torch.Generator().manual_seed(0)
    )
    assert x.shape == (2, 6, C.S, C.S) and raw.shape[1:] == (C.RAW_C, C.P, C.P)
    assert x[:, :3].min() >= -0.5 and x[:, :3].max() <= 0.5 and x[:, 3].min() >= 0
    # depth noise never turns a hole into a (tiny) valid depth
    clean = toy_cache["depth"][torch.tensor([3, 1])].float()
    assert torch.all(x[:, 3][clean == 0] == 0) and x[:, 3][x[:, 3] > 0].min() > 0.3
    assert set(local.tolist()) <= {0, 1} and len(tgt) == len(raw) == 4
    assert torch.all(raw[:, 6][raw[:, 6] == 0] == 0) and torch.all(
        raw[:, 3:6][(raw[:, 6:7] == 0).expand(-1, 3, -1, -1)] == 0
    )


def test_style_augmentation_changes_colour_only(toy_cache):
    """aug_style recolours the frame and its patches alike (any hue, permutations, grey) and
    leaves depth, geometry and targets as they are; 0 draws exactly the old batches."""
    frames = torch.tensor([0, 1, 2, 3])
    base = TrainConfig(aug_color=0.0, aug_depth=0.0)
    plain = augment_batch(torch, toy_cache, frames, base, torch.Generator().manual_seed(1))
    again = augment_batch(torch, toy_cache, frames, replace(base, aug_style=0.0), torch.Generator().manual_seed(1))
    for a, b in zip(plain, again):
        assert torch.equal(a, b)
    styled = augment_batch(torch, toy_cache, frames, replace(base, aug_style=1.0), torch.Generator().manual_seed(1))
    x0, raw0, _, tgt0, _ = plain
    x1, raw1, _, tgt1, _ = styled
    assert torch.equal(x0[:, 3:], x1[:, 3:]) and torch.equal(raw0[:, 3:], raw1[:, 3:]) and torch.equal(tgt0, tgt1)
    assert x1[:, :3].min() >= -0.5 and x1[:, :3].max() <= 0.5
    changed = [(x1[i, :3] - x0[i, :3]).abs().mean() > 0.01 for i in range(len(frames))]
    assert any(changed)
    with pytest.raises(ConfigError, match="aug_style"):
        replace(base, aug_style=1.5).validate()
    # aug_style_patches off: the frame is styled exactly as before, the patches not at all
    frame_only = augment_batch(torch, toy_cache, frames, replace(base, aug_style=1.0, aug_style_patches=False),
                               torch.Generator().manual_seed(1))
    assert torch.equal(frame_only[0], x1) and torch.equal(frame_only[1], raw0)
    # a share: each patch takes its frame's style or none, and the frames stay styled
    half = augment_batch(torch, toy_cache, frames, replace(base, aug_style=1.0, aug_style_patches=0.5),
                         torch.Generator().manual_seed(1))
    assert torch.equal(half[0], x1)
    as_styled = [torch.equal(half[1][i], raw1[i]) for i in range(len(raw1))]
    as_plain = [torch.equal(half[1][i], raw0[i]) for i in range(len(raw0))]
    assert all(s or p for s, p in zip(as_styled, as_plain))
    assert any(s and not p for s, p in zip(as_styled, as_plain)) and any(p and not s for s, p in zip(as_styled, as_plain))
    with pytest.raises(ConfigError, match="aug_style_patches"):
        replace(base, aug_style_patches=1.5).validate()


@pytest.mark.slow
def test_tiny_training_run_resumes_exports_and_fine_tunes(tmp_path, monkeypatch):
    import onnxruntime as ort

    import harvest.scene.dataset  # noqa: F401
    cfg = TrainConfig(
        train_seeds=(0, 4),
        val_seeds=(100000, 100002),
        epochs=2,
        phases=(0.5, 0.5),
        batch=2,
        render_workers=1,
        rpn_width=16,
        kpn_width=16,
    )
    out = tmp_path / "run"
    train(cfg, out)
    first = torch.load(out / "checkpoint.pt", weights_only=False)
    assert [h["phase"] for h in first["history"]] == [1, 3]
    path = train(replace(cfg, epochs=3), out, resume=True)  # one more epoch, same cache
    st = torch.load(out / "checkpoint.pt", weights_only=False)
    assert [h["epoch"] for h in st["history"]] == [1, 2, 3]
    assert (out / "loss_curve.png").stat().st_size > 1000
    # the exported graphs match torch
    rpn = RPN(16)
    rpn.load_state_dict(st["rpn"])
    rpn.eval()
    x = torch.randn(1, 6, C.S, C.S)
    ref = torch.sigmoid(rpn(x)[0]).detach().numpy()
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        ["hm"], {"image": x.numpy()}
    )[0]
    assert np.allclose(got, ref, atol=1e-4)
    assert path.with_name("tpmv2_kpn.onnx").is_file()
    # fine-tuning: a new run starts from these weights, with its own optimiser and schedule
    ft = tmp_path / "ft"
    with pytest.raises(ConfigError, match="init"):
        train(replace(cfg, epochs=1, init=str(tmp_path / "none.pt"), cache=str(out / "train_cache.npz")), ft)
    seen = {}
    real_load = RPN.load_state_dict

    def spy(self, sd, *a, **k):
        seen["w"] = {n: v.clone() for n, v in sd.items()}
        return real_load(self, sd, *a, **k)

    monkeypatch.setattr(RPN, "load_state_dict", spy)
    train(replace(cfg, epochs=1, init=str(out / "checkpoint.pt"), cache=str(out / "train_cache.npz")), ft)
    assert all(torch.equal(seen["w"][n], st["rpn"][n]) for n in st["rpn"])
    assert [h["epoch"] for h in torch.load(ft / "checkpoint.pt", weights_only=False)["history"]] == [1]


def test_shipped_onnx_graphs_load_into_torch_exactly():
    """Fine-tuning starts from the shipped graphs: folded BatchNorms become frozen identities."""
    import onnxruntime as ort

    from harvest.perception.tpmv2 import DEFAULT_MODEL
    from harvest.train.net import KPNExport, RPNExport
    from harvest.train.onnx_init import freeze_batchnorm, load_onnx_pair

    rpn, kpn = RPN(48), KPN(64, True)
    load_onnx_pair(rpn, kpn, DEFAULT_MODEL)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(1, 6, C.S, C.S)).astype(np.float32)
    got = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"]).run(None, {"image": x})
    with torch.no_grad():
        ref = RPNExport(rpn).eval()(torch.from_numpy(x))
    assert all(np.allclose(g, r.numpy(), atol=1e-4) for g, r in zip(got, ref))
    raw = rng.normal(size=(2, C.RAW_C, C.P, C.P)).astype(np.float32)
    feat = np.abs(rng.normal(size=(2, C.FEAT_C, C.PF, C.PF))).astype(np.float32)
    kpn_path = DEFAULT_MODEL.with_name("tpmv2_kpn.onnx")
    got = ort.InferenceSession(str(kpn_path), providers=["CPUExecutionProvider"]).run(None, {"raw": raw, "feat": feat})
    with torch.no_grad():
        ref = KPNExport(kpn).eval()(torch.from_numpy(raw), torch.from_numpy(feat))
    assert all(np.allclose(g, r.numpy(), atol=1e-4) for g, r in zip(got, ref))
    kpn.train()
    freeze_batchnorm(kpn)
    assert all(not m.training for m in kpn.modules() if isinstance(m, torch.nn.BatchNorm2d))
    with pytest.raises(ConfigError, match="init"):
        load_onnx_pair(RPN(16), KPN(16, True), DEFAULT_MODEL)  # other widths
