# Tenth stage (issue 26), trained and evaluated, not shipped (model card): the ninth stage
# (shipped 2026-12-25, init below) fine-tuned on 4,000
# frames no stage has seen, with half of them wrist-camera close views (stage 9: 35 %), because
# the close view's box recall (0.29 on held-out regions) lags the far view's (0.62) and the
# look-then-cut pipeline cuts from the close view. RPN never frozen, as stage 9.
#   harvest train --config configs/train_stage10.yaml --out runs/tpmv2_stage10
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
seed: 10
train_seeds: [12000, 16000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
render: {style_share: 0.6, close_share: 0.5}
epochs: 12
phases: [0.01, 1.0]
batch: 16
max_patches: 32
lr: 0.0007
weight_decay: 0.0001
threads: 1
render_workers: 2
bf16: false  # this machine (AMD EPYC, no AMX) runs bf16 autocast 10x slower than fp32
rpn_width: 48
kpn_width: 64
kfp: true
cache: ""
aug_color: 1.0
aug_depth: 1.0
init: harvest/models/tpmv2_rpn.onnx
