# --method auto (harvest.perception.auto_config.AutoConfig): both proposal sources, the
# network's keypoint head on every box, one fitted bunch score.
proposal_iou: 0.3  # A geometric box overlapping an RPN box by more is the same bunch (not proposed again).
match_iou: 0.3  # A head detection and a geometric one overlapping by more are the same bunch.
nms_iou: 0.5  # Final detections overlapping by more: the lower-scoring one is dropped.
nms_p3: 0.03  # [m] final detections whose P3 lie this close are one bunch too (the lower-scoring one is dropped).
head_min_conf: 0.15  # Below this mean structure confidence the geometric detection is kept instead.
cut_agree: 0.04  # [m] the head's fitted P3 replaces a geometric one only this close to it.
# Logistic bunch score over (rpn_score, geo_score, geo_match, head_conf, trusted_share, cut_fit, close);
# fitted by benchmarks/fit_auto_score.py on validation frames of the training split.
score_weights: [5.8007, 3.3208, 0.1360, 6.3464, 0.7044, 0.0701, 0.5700]
score_bias: -6.6218
keep_score: 0.35  # Operating point: detections scoring below are dropped.
fitted_on: "250 frames of data/val_far, data/val_close (train split), 1282 candidates, at 3f3cde6"
