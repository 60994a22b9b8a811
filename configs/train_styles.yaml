# Fourth stage (issue 26): the shipped graphs fine-tuned on far and close views in many
# appearance styles (harvest train --config configs/train_styles.yaml --out runs/tpmv2_styles).
# init is the shipped ONNX pair: its folded BatchNorms stay frozen (harvest.train.onnx_init).
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
seed: 3
train_seeds: [0, 4000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
render: {style_share: 0.6, close_share: 0.35}
epochs: 8
phases: [0.01, 0.75]
batch: 16
max_patches: 32
lr: 0.001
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
init: runs/tpmv2_ft3/tpmv2_rpn.onnx
