"""Ripeness from colour, the harvest rule, and labels carrying the true ripeness."""

import dataclasses
import json

import numpy as np
import pytest

from harvest.errors import HarvestError
from harvest.io.frame import labels_from_json, labels_to_json
from harvest.motion.robot import load_robot
from harvest.perception.ripeness import _srgb_to_linear, estimate_ripeness, linear_to_srgb, ripeness_of_hue
from harvest.pick.pipeline import is_ripe, labels_as_detections, load_pipeline_config, plan_pick
from harvest.scene.dataset import make_scene
from harvest.scene.render import PART_IDS
from harvest.types import Detection, PlanStatus


def _as_detection(b) -> Detection:
    return Detection(b.bbox2d, b.bbox3d, b.kpts2d, b.kpts3d, b.visibility, b.fruit_radius)


def _estimates(frame):
    """(true, estimated, sigma) per labelled bunch whose colour could be measured."""
    out = []
    for b in frame.labels.bunches:
        r = estimate_ripeness(frame, _as_detection(b))
        if r.truss is not None:
            out.append((b.ripeness, r.truss, r.sigma))
    return out


def _shift(rgb: np.ndarray, gains) -> np.ndarray:
    """A white-balance / exposure change: per-channel gains in linear light."""
    return linear_to_srgb(_srgb_to_linear(rgb) * np.asarray(gains))


def test_hue_scale_runs_from_green_to_red():
    r = ripeness_of_hue(np.array([130.0, 115.7, 74.8, 37.8, 20.0, -10.0]))
    assert r[0] == 0.0 and r[-1] == 1.0 and r[-2] == 1.0
    assert np.all(np.diff(r) >= 0)
    assert abs(r[1] - 0.2) < 1e-6 and abs(r[2] - 0.6) < 1e-6


def test_ripeness_error_on_rendered_frames_is_small():
    rows = [e for seed in range(200000, 200012) for e in _estimates(make_scene(seed, split="heldout")[1].frame)]
    assert len(rows) >= 20
    a = np.array(rows)
    err = np.abs(a[:, 0] - a[:, 1])
    assert np.median(err) <= 0.08
    # green and red trusses are told apart
    assert np.all(a[a[:, 0] < 0.15, 1] < 0.4) and np.all(a[a[:, 0] > 0.85, 1] > 0.6)


@pytest.mark.parametrize("gains", [(1.12, 1.0, 0.88), (0.88, 1.12, 1.0), (1.0, 0.88, 1.12), (0.6, 0.6, 0.6),
                                   (1.5, 1.5, 1.5)])
def test_white_balance_and_exposure_leave_the_decision_unchanged(gains):
    cfg = load_pipeline_config()
    frame = make_scene(200003, split="heldout")[1].frame
    shifted = dataclasses.replace(frame, rgb=_shift(frame.rgb, gains))
    moved = 0
    for b in frame.labels.bunches:
        d = _as_detection(b)
        r0, r1 = estimate_ripeness(frame, d), estimate_ripeness(shifted, d)
        if r0.truss is None:
            continue
        moved += 1
        assert abs(r1.truss - r0.truss) <= 1.5 * r0.sigma  # the sigma covers the white balance
        d0 = dataclasses.replace(d, ripeness=r0.truss, ripeness_sigma=r0.sigma, fruit_ripeness=r0.fruits)
        d1 = dataclasses.replace(d, ripeness=r1.truss, ripeness_sigma=r1.sigma, fruit_ripeness=r1.fruits)
        # a decision may flip only for a truss within a sigma of the rule's edge
        if is_ripe(d0, cfg) != is_ripe(d1, cfg):
            edge = cfg.ripe_min + cfg.ripe_k * r0.sigma
            assert abs(r0.truss - edge) < r0.sigma
    assert moved


def test_rule_refuses_unknown_unsure_and_green_fruits():
    cfg = load_pipeline_config()
    frame = make_scene(200003, split="heldout")[1].frame
    d = _as_detection(frame.labels.bunches[0])
    assert not is_ripe(d, cfg)  # unknown is not ripe
    assert is_ripe(dataclasses.replace(d, ripeness=0.9, ripeness_sigma=0.05), cfg)
    assert not is_ripe(dataclasses.replace(d, ripeness=0.6, ripeness_sigma=0.1), cfg)  # not sure enough
    assert not is_ripe(dataclasses.replace(d, ripeness=0.9, ripeness_sigma=0.05, fruit_ripeness={"OA": 0.1}), cfg)


def _first_frame_with_bunches(n: int):
    for seed in range(20, 80):
        frame = make_scene(seed)[1].frame
        full = [b for b in frame.labels.bunches if all(k in b.kpts3d for k in ("S1", "S2", "P3", "P4", "P5"))]
        if len(full) >= n:
            return frame
    pytest.fail("no scene with enough bunches")


def test_green_reachable_and_ripe_unreachable_is_no_ripe_target():
    frame = _first_frame_with_bunches(2)
    b = list(frame.labels.bunches)
    far = np.array([0.0, 0.0, 3.0])  # 3 m deeper: beyond the arm's reach
    b[0] = dataclasses.replace(b[0], ripeness=0.1, fruit_ripeness={})
    b[1] = dataclasses.replace(b[1], ripeness=0.95, fruit_ripeness={},
                               kpts3d={k: v + far for k, v in b[1].kpts3d.items()})
    for i in range(2, len(b)):
        b[i] = dataclasses.replace(b[i], ripeness=0.2, fruit_ripeness={})
    frame = dataclasses.replace(frame, labels=dataclasses.replace(frame.labels, bunches=tuple(b)))
    plan = plan_pick(frame, load_robot("ur5"), use_labels=True)
    assert plan.status == PlanStatus.NO_RIPE_TARGET
    assert plan.motion is None and "none is ripe" in plan.reason


def test_labels_round_trip_ripeness_and_accept_labels_without_it():
    frame = make_scene(200003, split="heldout")[1].frame
    data = labels_to_json(frame.labels)
    assert all(0 <= b["ripeness"] <= 1 for b in data["bunches"])
    back = labels_from_json(json.loads(json.dumps(data)), "labels.json")
    assert [b.ripeness for b in back.bunches] == [b.ripeness for b in frame.labels.bunches]
    assert back.bunches[0].fruit_ripeness == frame.labels.bunches[0].fruit_ripeness
    for b in data["bunches"]:
        b.pop("ripeness")
        b.pop("fruit_ripeness", None)
    old = labels_from_json(data, "labels.json")
    assert all(b.ripeness is None for b in old.bunches)
    # without a true ripeness, --use-labels measures it from colour like perception does
    dets = labels_as_detections(dataclasses.replace(frame, labels=old)).detections
    assert any(d.ripeness is not None and d.ripeness_sigma > 0 for d in dets)


def test_bad_ripeness_in_labels_names_the_field():
    frame = make_scene(200003, split="heldout")[1].frame
    data = labels_to_json(frame.labels)
    data["bunches"][0]["ripeness"] = 1.7
    with pytest.raises(HarvestError, match=r"bunches\[0\]\.ripeness"):
        labels_from_json(data, "labels.json")
    data["bunches"][0]["ripeness"] = 0.5
    data["bunches"][0]["fruit_ripeness"] = {"XX": 0.5}
    with pytest.raises(HarvestError, match="fruit_ripeness"):
        labels_from_json(data, "labels.json")


def _called_green(frame, dets, hue_alone: bool) -> int:
    from harvest.perception.ripeness import with_ripeness
    from harvest.types import DetectionResult, DetectStatus

    cfg = load_pipeline_config()
    if hue_alone:
        rs = [estimate_ripeness(frame, d) for d in dets]
        out = [dataclasses.replace(d, ripeness=r.truss, ripeness_sigma=r.sigma, fruit_ripeness=r.fruits) for d, r in zip(dets, rs)]
    else:
        out = list(with_ripeness(frame, DetectionResult(DetectStatus.OK, "", tuple(dets))).detections)
    return sum(1 for d, b in zip(out, frame.labels.bunches)
               if b.ripeness < 0.5 and d.ripeness is not None and is_ripe(d, cfg))


@pytest.mark.parametrize("kind", ["magenta light", "deeper green foliage"])
def test_a_strong_cast_or_another_foliage_green_calls_no_green_truss_ripe(kind):
    # a magenta grow light turns green fruit red for the hue alone; the foliage's white balance
    # undoes it, and the lower of the two readings keeps a foliage of another green from
    # reddening green fruit in turn
    hue_alone = today = 0
    for seed in (200006, 200014):
        plant, rf = make_scene(seed, split="heldout")
        frame = rf.frame
        if kind == "magenta light":
            rgb = _shift(frame.rgb, (1.5, 0.6, 1.6))
        else:  # only stems, peduncles, calyxes and leaves change colour
            rgb = frame.rgb.copy()
            fol = np.isin(rf.part, [PART_IDS[n] for n in ("stem", "peduncle", "subpeduncle", "calyx", "leaf")])
            rgb[fol] = _shift(frame.rgb[fol][None], (0.6, 1.0, 0.6))[0]
        shifted = dataclasses.replace(frame, rgb=rgb)
        dets = [_as_detection(b) for b in frame.labels.bunches]
        hue_alone += _called_green(shifted, dets, hue_alone=True)
        today += _called_green(shifted, dets, hue_alone=False)
    if kind == "magenta light":
        assert hue_alone >= 2  # the failure this guards against
    assert today == 0


def test_robust_ripeness_keeps_the_reading_as_seen_unless_the_white_balance_moves_it_past_the_floor():
    from harvest.perception.ripeness import SIGMA_FLOOR, robust_ripeness

    frame = make_scene(200003, split="heldout")[1].frame
    d = next(_as_detection(b) for b in frame.labels.bunches if estimate_ripeness(frame, _as_detection(b)).truss)
    seen = estimate_ripeness(frame, d)
    # no white balance to speak of: the reading as seen, unchanged
    assert robust_ripeness(frame, d, np.ones(3)) == seen
    assert robust_ripeness(frame, d, None) == seen
    # a white balance that greens the fruit by more than the floor: the lower reading wins,
    # with the larger sigma, and no fruit reads riper than either reading has it
    green = np.array([0.3, 1.0, 1.0])
    wb = estimate_ripeness(frame, d, green)
    assert seen.truss - wb.truss > SIGMA_FLOOR
    got = robust_ripeness(frame, d, green)
    assert got.truss == wb.truss and got.sigma == max(seen.sigma, wb.sigma)
    assert all(v <= min(seen.fruits.get(k, 1.0), wb.fruits.get(k, 1.0)) + 1e-12 for k, v in got.fruits.items())
    # one that reddens it: the reading as seen stays the lower one
    red = np.array([3.0, 1.0, 1.0])
    assert robust_ripeness(frame, d, red).truss == seen.truss
