# Fifth stage (issue 26): stage 4 fine-tuned again on 4,000 fresh frames (seeds 4000-7999) in the
# same randomised styles and views (harvest train --config configs/train_stage5.yaml --out runs/tpmv2_stage5).
# init is the shipped ONNX pair: its folded BatchNorms stay frozen (harvest.train.onnx_init).
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
seed: 4
train_seeds: [4000, 8000]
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
cache: ""
aug_color: 1.0
aug_depth: 1.0
init: runs/tpmv2_styles/tpmv2_rpn.onnx
