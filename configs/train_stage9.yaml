# Ninth stage (issue 26): the shipped stage 4 fine-tuned on 4,000 frames no stage has seen, with
# the box branch (RPN) trained to the end. Stages 5-8 froze the RPN for their last third, and
# issue 26 reads the RPN's stall as the cause of the far view's low box recall.
#   harvest train --config configs/train_stage9.yaml --out runs/tpmv2_stage9
# init is the shipped stage 4 pair; one change against stage 5 (fresh data, as stage 5 had):
# phases end at 1.0, so the RPN is never frozen.
# The 'toon' shading mode is never drawn here: it is the held-out style split (--split style).
# Run as 14 epochs, shortened to 11 on --resume after epoch 4 to fit the session (the cosine
# schedule then decays over 11).
seed: 9
train_seeds: [8000, 12000]
val_seeds: [100000, 100060]
train_split: train
val_split: heldout
render: {style_share: 0.6, close_share: 0.35}
epochs: 11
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
