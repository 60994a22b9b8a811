# Second stage of the shipped TPMv2 run: fine-tune the base run's weights
# (harvest train --config configs/train.yaml --out runs/tpmv2_final, then
#  harvest train --config configs/train_finetune.yaml --out runs/tpmv2_ft).
# Phase 3 of the base run froze an RPN whose box recall had not converged; this stage trains
# both networks jointly again (phase-2 weights) and freezes the RPN only for the last epochs.
seed: 1
train_seeds: [0, 8000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
epochs: 10
phases: [0.01, 0.8]
batch: 16
max_patches: 32
lr: 0.001
weight_decay: 0.0001
threads: 1
render_workers: 2
bf16: true
rpn_width: 48
kpn_width: 64
kfp: true
cache: runs/tpmv2_final/train_cache.npz
aug_color: 1.0
aug_depth: 1.0
init: runs/tpmv2_final/checkpoint.pt
