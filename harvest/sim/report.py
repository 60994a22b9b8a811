"""Summary table and plots of a simulation batch."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harvest.io.frame import write_atomic, write_json

FAILURE_ORDER = ("none", "no_detection", "no_ripe_target", "wrong_target", "unripe_cut", "ik", "planner", "collision",
                 "limits", "missed_cut", "error")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def summarise(rows: dict[int, dict[str, Any]], out: Path) -> dict[str, Any]:
    """Write OUT/summary.json, OUT/summary.md and the PNG plots; return the summary."""
    n = len(rows)
    counts = {f: 0 for f in FAILURE_ORDER}
    for r in rows.values():
        counts[r.get("failure", "error")] = counts.get(r.get("failure", "error"), 0) + 1
    ok = counts["none"]
    total_ms = [r["timings_ms"]["total"] for r in rows.values() if "timings_ms" in r and "total" in r["timings_ms"]]
    stages = sorted({k for r in rows.values() for k in r.get("timings_ms", {})})
    stage_stats = {
        k: {
            "median": _pct([r["timings_ms"][k] for r in rows.values() if k in r.get("timings_ms", {})], 50),
            "p95": _pct([r["timings_ms"][k] for r in rows.values() if k in r.get("timings_ms", {})], 95),
        }
        for k in stages
    }
    hit: dict[str, int] = {}
    for r in rows.values():
        if r.get("failure") == "collision" and r.get("collisions"):
            # 'cutter_blade_a|plant1/twine@1.4s' -> 'twine'; 'plant0/bunch2/fruit_OA@..' -> 'fruit'
            what = r["collisions"][0].split("|")[-1].split("@")[0].split("/")[-1]
            what = what.split("_")[0].rstrip("0123456789")
            hit[what] = hit.get(what, 0) + 1
    dur = [r["duration_s"] for r in rows.values() if r.get("failure") == "none" and "duration_s" in r]
    # a cut truss that is unripe is a wrong pick however clean the motion
    cut_ripe = [r["target_ripeness"] for r in rows.values() if "target_ripeness" in r and "cut_error_mm" in r]
    unripe_cuts = counts.get("unripe_cut", 0)
    summary: dict[str, Any] = {
        "scenes": n,
        "success": ok,
        "success_rate": ok / n if n else 0.0,
        "failures": counts,
        "latency_ms": stage_stats,
        "duration_s_median": _pct(dur, 50),
        "touching_trajectories": counts["collision"],
        "unripe_cuts": unripe_cuts,
        "cut_ripeness_median": _pct(cut_ripe, 50),
        "scenes_with_ripe_truss": sum(1 for r in rows.values() if r.get("n_ripe", 0) > 0),
        "collision_with": hit,
    }
    lines = [
        f"scenes {n}   success {ok}/{n} = {summary['success_rate']:.1%}",
        "",
        "| failure | count | share |",
        "|---|---|---|",
        *[f"| {f} | {c} | {c / n:.1%} |" for f, c in counts.items() if n and c],
        "",
        f"collisions by what was hit first: {hit}" if hit else "collisions: none",
        f"unripe trusses cut: {unripe_cuts}; scenes with a ripe truss in view: {summary['scenes_with_ripe_truss']}",
        "",
        "| stage | median ms | p95 ms |",
        "|---|---|---|",
        *[f"| {k} | {v['median']:.1f} | {v['p95']:.1f} |" for k, v in stage_stats.items()],
    ]
    moved = [r for r in rows.values() if r.get("rail_moved") is not None]
    if moved:  # --rail: the fixed-base row beside the one with the platform moved
        fixed_ok = sum(1 for r in rows.values() if r.get("failure") == "none" and r.get("rail_moved") is None)
        reach = sum(1 for r in rows.values() if (r.get("fixed_base") or r).get("status") == "out_of_reach")
        summary["rail"] = {"fixed_base_success": fixed_ok, "rail_success": ok, "moved": len(moved),
                           "out_of_reach_fixed_base": reach}
        lines += ["", f"rail: {fixed_ok}/{n} at a fixed base, {ok}/{n} with the rail; {reach} out of reach at the "
                      f"fixed base, {len(moved)} moved (shifts {sorted(r['rail_moved'] for r in moved)} m)"]
    cyc = [r for r in rows.values() if r.get("cycle")]
    if cyc:
        present = sum(r.get("ripe_present", 0) for r in cyc)
        got = sum(r.get("ripe_picked", 0) for r in cyc)
        summary["cycle"] = {"plants": len(cyc), "ripe_present": present, "ripe_picked": got,
                            "ripe_recall": got / present if present else float("nan"),
                            "unripe_cut": sum(r.get("unripe_cut", 0) for r in cyc),
                            "contacts": sum(r.get("contacts", 0) for r in cyc),
                            "cycle_s_median": _pct([r["cycle_s"] for r in cyc if r.get("cycle_s")], 50)}
        c = summary["cycle"]
        lines += ["", f"harvest cycle: {c['ripe_picked']}/{c['ripe_present']} ripe trusses within reach picked "
                      f"({c['ripe_recall']:.1%}), unripe cut {c['unripe_cut']}, contacts {c['contacts']}, "
                      f"cycle {c['cycle_s_median']:.2f} s median"]
    summary["table"] = "\n".join(lines)
    write_json(out / "summary.json", summary)
    write_atomic(out / "summary.md", summary["table"] + "\n")
    _plots(rows, out, total_ms)
    return summary


def _plots(rows: dict[int, dict[str, Any]], out: Path, total_ms: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(20, 4))
    poses: dict[str, list[bool]] = {}
    for r in rows.values():
        poses.setdefault(r.get("pose_class", "unknown"), []).append(r.get("failure") == "none")
    names = sorted(poses)
    axes[0].bar(names, [np.mean(poses[k]) for k in names], color="tab:green")
    for i, k in enumerate(names):
        axes[0].text(i, 0.02, f"n={len(poses[k])}", ha="center")
    axes[0].set(title="success by bunch pose", ylim=(0, 1))
    occ = [(r["occlusion"], r.get("failure") == "none") for r in rows.values() if "occlusion" in r]
    if occ:
        edges = np.linspace(0, 1, 6)
        o = np.array(occ, dtype=float)
        idx = np.clip(np.digitize(o[:, 0], edges) - 1, 0, 4)
        rate = [o[idx == i, 1].mean() if np.any(idx == i) else 0 for i in range(5)]
        axes[1].bar([f"{edges[i]:.1f}-{edges[i + 1]:.1f}" for i in range(5)], rate, color="tab:orange")
    axes[1].set(title="success by occlusion (share of keypoints not visible)", ylim=(0, 1))
    if total_ms:
        axes[2].hist(total_ms, bins=30, color="tab:blue")
        axes[2].axvline(np.median(total_ms), color="k", ls="--", label=f"median {np.median(total_ms):.0f} ms")
        axes[2].legend()
    axes[2].set(title="frame -> verified trajectory latency", xlabel="ms")
    present = [x for r in rows.values() for x in r.get("ripeness_true", []) if x is not None]
    cut = [r["target_ripeness"] for r in rows.values() if "target_ripeness" in r and "cut_error_mm" in r]
    bins = np.linspace(0, 1, 11)
    if present:
        axes[3].hist(present, bins=bins, color="0.75", label=f"trusses present ({len(present)})")
    if cut:
        axes[3].hist(cut, bins=bins, color="tab:red", label=f"trusses cut ({len(cut)})")
    axes[3].axvline(0.5, color="k", ls="--", lw=1)
    axes[3].set(title="ripeness: cut vs present (unripe < 0.5)", xlabel="true ripeness (0 green .. 1 red)")
    if present or cut:
        axes[3].legend()
    fig.tight_layout()
    tmp = out / ".plots.png.tmp.png"
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(out / "summary.png")
