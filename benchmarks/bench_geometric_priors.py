"""The geometric method on plants outside the generator's ranges: which remaining priors hurt.

    python benchmarks/bench_geometric_priors.py [--seeds 12]

Each row moves one plant parameter past configs/plant.yaml's range (the geometric method's
skeleton priors were measured on that generator: knee reach and rise, S1 offset, truss extent,
fruits per truss, stem angle, fruit radius range) and scores the method on D435 frames at
0.4-0.6 m, score >= 0.4: 2D precision / recall, PCK3D@20 mm and the cut-zone error (median).
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import numpy as np

CASES = {
    "in range (reference)": {},
    "9-10 fruits (prior: max_bunch_fruits 6)": {"fruits": (9, 10)},
    "rachis 20-24 cm (prior: max_bunch_extent 0.2 m)": {"rachis_length": (0.2, 0.24)},
    "knee 9-12 cm (prior: knee_reach / knee_rise)": {"knee_length": (0.09, 0.12)},
    "S1 13-15 cm above S2 (prior: s1_offset)": {"s1_offset": (0.13, 0.15)},
    "fruit r 36-39 mm (prior: fruit_radius <= 40 mm)": {"fruit_radius": (0.036, 0.039)},
    "stem lean 20-30 deg (prior: stem_max_angle 25)": {"stem_lean_deg": (20.0, 30.0)},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=500)
    a = ap.parse_args()
    from harvest.eval.metrics import cut_zone_error, evaluate_detections, match_detections
    from harvest.perception.geometric import detect_geometric
    from harvest.scene.dataset import make_scene
    from harvest.scene.plant_config import load_plant_config
    from harvest.scene.render_config import load_render_config

    base = load_plant_config()
    rc = dataclasses.replace(load_render_config(), cameras=("d435",), heldout_cameras=(), distance=(0.4, 0.6))
    print("| plants | 2D prec. | recall | PCK3D@20 | cut zone median mm (n) |\n|---|---|---|---|---|")
    for name, kw in CASES.items():
        pc = dataclasses.replace(base, **kw)
        pairs, cz = [], []
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            _, rf = make_scene(seed, plant_config=pc, render_config=rc)
            f = rf.frame
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                dets = detect_geometric(f).detections
            pairs.append((f.labels, dets))
            kept = [d for d in dets if d.score >= 0.4]
            m = match_detections(f.labels.bunches, kept, 0.5)
            cz += [cut_zone_error(f.labels.bunches[gi], kept[di]) for gi, di in m.pairs]
        m = evaluate_detections(pairs, min_score=0.4, folds=1)
        cz = [c for c in cz if np.isfinite(c)]
        med = f"{np.median(cz):.1f} ({len(cz)})" if cz else "n/a"
        print(f"| {name} | {m['precision_2d']:.2f} | {m['recall_2d']:.2f} | {m['pck3d_20mm_global']:.2f} | {med} |",
              flush=True)


if __name__ == "__main__":
    main()
