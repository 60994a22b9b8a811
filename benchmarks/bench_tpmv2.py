"""Latency of TPMv2 (onnxruntime, CPU) next to the geometric method, per frame.

    python benchmarks/bench_tpmv2.py [--frames N] [--repeat R] [--threads 1|2]

Renders N held-out generator frames (seeds >= 100000), warms up, then times ``detect`` R times
per frame and prints median and p95 [ms], with TPMv2's stage breakdown.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--no-geometric", action="store_true")
    args = ap.parse_args()

    import harvest.perception.tpmv2 as T
    from harvest.scene.dataset import make_scene

    if args.threads != 2:
        import functools

        @functools.lru_cache(maxsize=2)
        def _patched(rpn, kpn, mtimes):  # rebuild sessions with the requested thread count
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = args.threads
            return tuple(
                ort.InferenceSession(p, opts, providers=["CPUExecutionProvider"]) for p in (rpn, kpn)
            )

        T._sessions = _patched
    frames = [make_scene(100000 + i)[1].frame for i in range(args.frames)]
    methods = {"tpmv2": lambda f: T.detect_tpmv2(f)}
    if not args.no_geometric:
        try:
            from harvest.perception.geometric import detect_geometric

            methods["geometric"] = detect_geometric
        except ImportError as e:
            print(f"geometric method unavailable: {e}")
    from harvest.perception.auto import detect_auto

    methods["auto"] = detect_auto
    print(f"{len(frames)} frames x {args.repeat} repeats, onnxruntime threads {args.threads}")
    print(f"{'method':<10} {'median ms':>10} {'p95 ms':>8} {'bunches':>8}")
    stages: dict[str, list[float]] = {}
    for name, fn in methods.items():
        fn(frames[0])  # warm-up: session creation, caches
        ts, nb = [], []
        for f in frames:
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                res = fn(f)
                ts.append((time.perf_counter() - t0) * 1e3)
                nb.append(len(res.detections))
                if name == "tpmv2":
                    for k, v in res.timings_ms.items():
                        stages.setdefault(k, []).append(v)
        print(f"{name:<10} {np.median(ts):>10.1f} {np.percentile(ts, 95):>8.1f} {np.mean(nb):>8.1f}")
    print("tpmv2 stages (median ms): " + ", ".join(f"{k} {np.median(v):.1f}" for k, v in stages.items()))


if __name__ == "__main__":
    main()
