# The shipped TPMv2 run (harvest train --config configs/train.yaml --out runs/tpmv2_final).
seed: 0
train_seeds: [0, 8000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
epochs: 10
phases: [0.34, 0.67]
batch: 16
max_patches: 32
lr: 0.002
weight_decay: 0.0001
threads: 1
render_workers: 2
bf16: true
rpn_width: 48
kpn_width: 64
kfp: true
cache: ""
aug_color: 1.0
aug_depth: 1.0
