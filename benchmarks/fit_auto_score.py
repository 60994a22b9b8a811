"""Fit ``--method auto``'s bunch score on validation frames and choose its operating point.

    python benchmarks/fit_auto_score.py data/val_far data/val_close [--model DIR] \\
        [--min-precision P] [--write configs/auto.yaml]

Validation frames come from the *train* split at seeds no training frame uses, never from a
held-out split:
    harvest render --split train --seed 400000 --count 150 --style-share 0.6 --out data/val_far
    harvest render --split train --seed 410000 --count 100 --style-share 0.6 --view close --out data/val_close

Every proposal that reaches the keypoint head (``harvest.perception.auto.candidates``) is a
sample: positive when its 2D box overlaps a labelled bunch by IoU > 0.5. The score is an
L2-regularised logistic regression over ``SCORE_FEATURES`` (Newton steps). The operating point
is the ``keep_score`` with the best frame-level F1 (after the same suppression as ``detect_auto``, on bunches
with >= 6 keypoints in view); with ``--min-precision`` the highest-recall one reaching that precision.
Prints the fit and the precision/recall curve; ``--write`` puts the weights into the YAML.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import warnings
from pathlib import Path

import numpy as np

MATCH_IOU = 0.5


def _samples(folders: list[Path], model: Path | None, limit: int | None):
    from tqdm import tqdm

    from harvest.eval.evaluate import frame_dirs
    from harvest.geometry import iou_2d
    from harvest.io.frame import read_frame
    from harvest.perception.auto import candidates

    frames = []
    dirs = [d for f in folders for d in frame_dirs(f)[:limit]]
    for d in tqdm(dirs, desc="candidates", unit="frame"):
        frame = read_frame(d)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, cands, _, _ = candidates(frame, model)
        gts = [b for b in (frame.labels.bunches if frame.labels else ())]
        rows = []
        for c in cands:
            ious = [iou_2d(np.asarray(c.detection.bbox2d), np.asarray(g.bbox2d)) for g in gts]
            j = int(np.argmax(ious)) if ious else -1
            rows.append((c.features, j if j >= 0 and ious[j] > MATCH_IOU else -1, c.detection))
        counted = {i for i, g in enumerate(gts) if sum(v != "out_of_view" for v in g.visibility.values()) >= 6}
        frames.append((rows, counted))
    return frames


def _fit(X: np.ndarray, y: np.ndarray, l2: float = 1e-2, steps: int = 30) -> tuple[np.ndarray, float]:
    A = np.column_stack([X, np.ones(len(X))])
    w = np.zeros(A.shape[1])
    reg = np.full(A.shape[1], l2)
    reg[-1] = 0.0
    for _ in range(steps):
        p = 1 / (1 + np.exp(-A @ w))
        g = A.T @ (p - y) + reg * w
        H = (A * (p * (1 - p))[:, None]).T @ A + np.diag(reg) + 1e-9 * np.eye(len(w))
        w -= np.linalg.solve(H, g)
    return w[:-1], float(w[-1])


def _curve(frames, w: np.ndarray, b: float, cfg, thresholds: np.ndarray):
    """(keep_score, precision, recall) per threshold, with ``detect_auto``'s own scoring and
    selection (``bunch_score``, ``keep_bunches``) under the fitted weights."""
    from dataclasses import replace

    from harvest.perception.auto import bunch_score, keep_bunches

    fitted = replace(cfg, score_weights=tuple(float(v) for v in w), score_bias=float(b))
    n_gt = sum(len(c) for _, c in frames)
    out = []
    for t in thresholds:
        at = replace(fitted, keep_score=float(t))
        tp = fp = 0
        for rows, counted in frames:
            scored = [(bunch_score(f, at), det) for f, _, det in rows]
            found: set[int] = set()
            for i in keep_bunches(scored, at):
                j = rows[i][1]
                if j < 0:
                    fp += 1
                elif j in counted and j not in found:
                    tp += 1
                    found.add(j)
        out.append((float(t), tp / max(tp + fp, 1), tp / max(n_gt, 1)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", type=Path, nargs="+")
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--limit", type=int, default=None, help="frames per folder")
    ap.add_argument("--min-precision", type=float, default=None)
    ap.add_argument("--write", type=Path, default=None, help="the auto.yaml to update")
    a = ap.parse_args()
    from harvest.perception.auto_config import SCORE_FEATURES, load_auto_config

    cfg = load_auto_config()
    frames = _samples(a.folders, a.model, a.limit)
    X = np.array([f for rows, _ in frames for f, _, _ in rows])
    y = np.array([float(j >= 0) for rows, _ in frames for _, j, _ in rows])
    w, b = _fit(X, y)
    print(f"{len(frames)} frames, {len(y)} candidates, {int(y.sum())} positive")
    print("weights: " + ", ".join(f"{n} {v:+.3f}" for n, v in zip(SCORE_FEATURES, w)) + f", bias {b:+.3f}")
    curve = _curve(frames, w, b, cfg, np.round(np.arange(0.05, 0.96, 0.05), 2))
    print("| keep_score | precision | recall |\n|---|---|---|")
    for t, p, r in curve:
        print(f"| {t:.2f} | {p:.3f} | {r:.3f} |")
    ok = [c for c in curve if a.min_precision is not None and c[1] >= a.min_precision]
    best = max(ok, key=lambda c: (c[2], -c[0])) if ok else max(curve, key=lambda c: 2 * c[1] * c[2] / max(c[1] + c[2], 1e-9))
    print(f"operating point: keep_score {best[0]:.2f} (precision {best[1]:.3f}, recall {best[2]:.3f})"
          + ("" if ok else " (best F1" + ("" if a.min_precision is None else f"; none reaches {a.min_precision}") + ")"))
    if a.write:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        names = ", ".join(str(f) for f in a.folders)
        text = a.write.read_text()
        text = re.sub(r"^score_weights: .*$", "score_weights: [" + ", ".join(f"{v:.4f}" for v in w) + "]", text, flags=re.M)
        text = re.sub(r"^score_bias: .*$", f"score_bias: {b:.4f}", text, flags=re.M)
        text = re.sub(r"^keep_score: [0-9.]+", f"keep_score: {best[0]:.2f}", text, flags=re.M)
        text = re.sub(r'^fitted_on: .*$', f'fitted_on: "{len(frames)} frames of {names} (train split), '
                      f'{len(y)} candidates, at {rev}"', text, flags=re.M)
        a.write.write_text(text)
        print(f"wrote {a.write}")


if __name__ == "__main__":
    main()
