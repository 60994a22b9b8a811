# Sixth stage (issue 26): stage 5 fine-tuned on stage 4's 4,000 frames (train split, seeds 0-3999,
# the same randomised styles and close views) with appearance augmentation past any one renderer
# (aug_style: tone curves, any hue, channel permutations, grey), so that boxes and keypoints come
# from shape and depth; ripeness is measured from colour outside the network.
#   harvest train --config configs/train_stage6.yaml --out runs/tpmv2_stage6
# init is stage 5's ONNX pair (configs/train_stage5.yaml): its folded BatchNorms stay frozen.
# cache reuses stage 4's rendered frames (configs/train_styles.yaml renders them when missing).
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
seed: 6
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
init: runs/tpmv2_stage5/tpmv2_rpn.onnx
