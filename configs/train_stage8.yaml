# Eighth stage (issue 26): stage 7 with the appearance style on 30 % of the keypoint head's patches.
# Stage 6 styled every patch: recall up (close 0.202 -> 0.258), close cut zone 12.4 -> 20.0 mm.
# Stage 7 styled none: cut zone 4.7 mm, precision up, recall down (close 0.167). A share in between
# is meant to keep both: the head learns shape on the styled share and the colour cue on the rest.
#   harvest train --config configs/train_stage8.yaml --out runs/tpmv2_stage8
# init is stage 5's ONNX pair (configs/train_stage5.yaml), as stages 6 and 7: one change between them.
# cache reuses stage 4's rendered frames (configs/train_styles.yaml renders them when missing).
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
seed: 8
train_seeds: [0, 4000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
render: {style_share: 0.6, close_share: 0.35}
epochs: 6
phases: [0.01, 0.67]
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
cache: runs/tpmv2_styles/train_cache.npz
aug_color: 1.0
aug_depth: 1.0
aug_style: 0.7
aug_style_patches: 0.3
init: runs/tpmv2_stage5/tpmv2_rpn.onnx
