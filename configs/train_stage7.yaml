# Seventh stage (issue 26): stage 6 with the appearance augmentation on the RPN's frame only.
# Stage 6 (aug_style on the frame and its patches) found more bunches everywhere but moved the
# close cut zone from 12.4 to 20.0 mm: hue rotations and grey take away the colour that tells
# the green peduncle from the red fruit in the keypoint head's patches. Here the head's patches
# keep their colours (aug_style_patches: false) while the box branch learns from shape and depth.
#   harvest train --config configs/train_stage7.yaml --out runs/tpmv2_stage7
# init is stage 5's ONNX pair (configs/train_stage5.yaml), as stage 6's: one change between them.
# cache reuses stage 4's rendered frames (configs/train_styles.yaml renders them when missing).
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
seed: 7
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
aug_style_patches: false
init: runs/tpmv2_stage5/tpmv2_rpn.onnx
