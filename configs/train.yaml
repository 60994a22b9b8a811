# TPMv2 training (harvest train --config configs/train.yaml --out runs/tpmv2).
# Sized for ~25 minutes on a heavily shared 2-core CPU with bf16 autocast; see harvest/models/MODEL_CARD.md.
seed: 0
train_seeds: [0, 1250]        # generator seeds [low, high) rendered once into <out>/train_cache.npz
val_seeds: [100000, 100040]   # held out (evaluation uses seeds >= 100000), generator defaults
epochs: 10
phases: [0.34, 0.67]          # phase ends as fractions of epochs (paper: 40/120 and 80/120)
batch: 16
max_patches: 32
lr: 0.002
weight_decay: 0.0001
threads: 1                    # 1 beats 2 when the 2 cores are shared (OpenMP barriers starve)
render_workers: 2
bf16: true
rpn_width: 48
kpn_width: 64
kfp: true
cache: ""
aug_color: 1.0
aug_depth: 1.0
