# Third stage of the shipped TPMv2 run: the keypoint network alone, on the stage-2 weights
# (harvest train --config configs/train_finetune.yaml --out runs/tpmv2_ft, then
#  harvest train --config configs/train_finetune_kpn.yaml --out runs/tpmv2_ft3).
# A third joint stage traded box precision for keypoints (model card); here the RPN stays
# frozen (phase 3 in every epoch), so the boxes are stage 2's and only the keypoints move.
seed: 2
train_seeds: [0, 8000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
epochs: 10
phases: [0.01, 0.01]
batch: 16
max_patches: 32
lr: 0.0005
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
init: runs/tpmv2_ft/checkpoint.pt
