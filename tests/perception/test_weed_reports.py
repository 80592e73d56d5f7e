"""The live weed reporter (:class:`~bonnbot_opt.perception.weed_reports.LiveWeedReporter`, what the ROS detector node
runs): one report per weed when its track ends, at its observations' mean, stamped with its last image; leaves and
weeds seen again are not reported; and on a rendered row with the ``stems`` detector it reports exactly the weeds the
simulator's offline perception link makes targets of."""

from __future__ import annotations

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.perception.camera import PinholeCamera
from bonnbot_opt.perception.types import Detection
from bonnbot_opt.perception.weed_reports import LiveWeedReporter, ReportedWeed, ReportSettings

CAM = PinholeCamera.d455()
STEP = 0.5 / 15.0  # m per frame: 0.5 m/s at 15 Hz
T0 = 100.0


def _stamp(k: int) -> float:
    return T0 + k / 15.0


class _Plant:
    def __init__(self, x: float, y: float, frames: range | set[int], label: str = "weed", score: float = 0.9,
                 size_px: float = 20.0) -> None:
        self.xy, self.frames, self.label, self.score, self.size = (x, y), set(frames), label, score, size_px
        self.seen: list[int] = []  # the frames it was detected in (set by _play)


def _play(plants: list[_Plant], settings: ReportSettings | None = None, n: int = 45
          ) -> tuple[list[ReportedWeed], LiveWeedReporter]:
    """The robot drives along world x at 0.5 m/s; each plant is detected (a box of its size centred on its stem) in
    its frames while the box lies inside the image."""
    rep = LiveWeedReporter(detector=None, camera=CAM, settings=settings)  # type: ignore[arg-type]
    out: list[ReportedWeed] = []
    for p in plants:
        p.seen = []
    for k in range(n):
        pose = (k * STEP, 0.0, 0.0)
        dets = []
        for p in plants:
            if k not in p.frames:
                continue
            u, v = CAM.world_to_image(np.array([p.xy]), pose)[0]
            h = p.size / 2
            if h < u < CAM.width - h and h < v < CAM.height - h:
                dets.append(Detection((u - h, v - h, u + h, v + h), p.label, p.score))
                p.seen.append(k)
        out += rep.track(dets, pose, _stamp(k))
    return out + rep.finish(), rep


def test_a_weed_seen_in_many_frames_is_reported_once_when_its_track_ends_at_its_position() -> None:
    """Reported once, at the frame its track ended (not while in view), at the mean of its back-projected
    observations (its stem here, exactly) and stamped with its last observation's image; a crop and a plant
    seen in 2 frames (never confirmed) are not reported."""
    weed, crop, glimpse = _Plant(1.2, 0.1, range(100)), _Plant(1.3, -0.2, range(100), "crop"), \
        _Plant(1.5, 0.3, {20, 21})
    out, rep = _play([weed, crop, glimpse])
    assert len(out) == 1, out
    w = out[0]
    assert (w.x, w.y) == pytest.approx(weed.xy, abs=1e-9)
    assert len(weed.seen) > 15 and w.frame > weed.seen[-1]  # when its track ended (it left the view), not before
    assert w.stamp == _stamp(weed.seen[-1]) and w.hits == len(weed.seen)  # stamped with its last observation
    assert rep.counts["crop_tracks"] == 1 and rep.counts["unconfirmed"] == 1 and rep.counts["reported"] == 1


def test_a_short_weak_track_beside_a_persistent_weed_is_its_leaf_and_waits_for_it() -> None:
    """A blade tip (4 frames, score 0.4, 5 cm from a weed seen in every frame, score 0.9) is dropped; without the
    leaf rule it is reported when its own track ends. A real weed beside it (score 0.85) that ends first is
    reported only when the persistent weed's track ends (it could have been its leaf until then)."""
    owner = _Plant(1.2, 0.0, range(100), size_px=40.0)
    tip = _Plant(1.17, 0.04, range(10, 14), score=0.4, size_px=16.0)
    out, rep = _play([owner, tip])
    assert [(round(w.x, 3), round(w.y, 3)) for w in out] == [owner.xy] and rep.counts["leaves"] == 1
    out, rep = _play([owner, tip], ReportSettings(leaf_rule=None))
    assert len(out) == 2 and rep.counts["leaves"] == 0
    tip_end = next(w for w in out if abs(w.x - tip.xy[0]) < 1e-6).frame
    owner_end = next(w for w in out if abs(w.x - owner.xy[0]) < 1e-6).frame
    assert tip_end < owner_end  # unseen for max_age frames: it ended first
    strong = _Plant(1.17, 0.04, range(10, 14), score=0.85, size_px=16.0)
    out, _ = _play([owner, strong])
    assert len(out) == 2
    assert {w.frame for w in out} == {owner_end}  # it waited for the possible owner's end, then was reported
    assert next(w for w in out if abs(w.x - strong.xy[0]) < 1e-6).stamp == pytest.approx(_stamp(13))


def test_a_weed_seen_again_is_not_reported_twice_and_two_weeds_3cm_apart_stay_two() -> None:
    """A weed whose track broke in two (unseen for longer than max_age) is one report (merged); a second weed
    3 cm away stays a report of its own; with no merge radius the broken track is two reports."""
    broken = set(range(5, 10)) | set(range(15, 100))
    a, b = _Plant(1.2, 0.0, broken), _Plant(1.2, 0.03, range(100))
    out, rep = _play([a, b], ReportSettings(max_age=2))
    assert len(out) == 2 and rep.counts["merged"] == 1, (out, rep.counts)
    assert sorted(round(w.y, 3) for w in out) == [0.0, 0.03]
    out, rep = _play([a, b], ReportSettings(max_age=2, merge_radius_m=0.0))
    assert len(out) == 3 and rep.counts["merged"] == 0


def test_the_map_of_reported_weeds_forgets_old_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    """Once the map is full it keeps only the recent frames' weeds: with no frame kept, the broken track's second
    half is a new weed again (so the bound really drops weeds; a weed stays in view ~25 frames, 300 are kept)."""
    monkeypatch.setattr(LiveWeedReporter, "MAP_LIMIT", 0)
    monkeypatch.setattr(LiveWeedReporter, "MAP_KEEP_FRAMES", 0)
    out, rep = _play([_Plant(1.2, 0.0, set(range(5, 10)) | set(range(15, 100)))], ReportSettings(max_age=2))
    assert len(out) == 2 and rep.counts["merged"] == 0


def test_report_settings_are_checked() -> None:
    with pytest.raises(InvalidInputError, match="^report: a live reporter reports a weed when its track ends"):
        ReportSettings(report="confirmed").validate()
    with pytest.raises(InvalidInputError, match="^merge_radius_m: must be a finite number >= 0 m"):
        ReportSettings(merge_radius_m=-0.01).validate()
    with pytest.raises(InvalidInputError, match="^min_hits: must be an integer >= 1"):
        ReportSettings(min_hits=0).validate()


def test_on_a_rendered_row_the_live_reporter_reports_the_offline_perception_links_targets() -> None:
    """``stems`` on a rendered sugar-beet row (true poses): frame by frame, the live reporter gives exactly the
    targets the simulator's perception link makes offline from the same detector (its end-of-track positions, the
    leaf rule on whole tracks with the waiting report, the 2 cm merge), and they are the row's weeds."""
    from scipy.spatial import cKDTree

    from bonnbot_opt.perception.detectors import make_detector
    from bonnbot_opt.perception.synth import RowConfig, generate_row
    from bonnbot_opt.perception.weed_reports import drop_leaves
    from bonnbot_opt.sim.perception_link import PerceptionSpec, _position, merge_targets, perceive

    row = generate_row(RowConfig(length_m=1.5, crop="sugar_beet", seed=32))
    tracks, poses = perceive(row, "stems", localizations=("truth",))
    ev = [e for e in tracks["truth"] if e.label_end == "weed"]
    world = np.array([_position(e, None, row, poses["truth"]) for e in ev])
    keep, frames = drop_leaves(ev, world, np.array([e.end_frame for e in ev], float), PerceptionSpec(), row.camera.gsd)
    offline = world[keep][merge_targets(world[keep], frames, 0.02)]
    rep = LiveWeedReporter(make_detector("stems", row.camera), row.camera)
    out: list[ReportedWeed] = []
    for k in range(len(row)):
        out += rep.step(row.render(k).rgb, row.true_pose(k)[0], float(row.frame_times[k]))
    out += rep.finish()
    live = np.array([[w.x, w.y] for w in out])
    assert len(live) == len(offline) > 15, (len(live), len(offline))
    d, _ = cKDTree(offline).query(live)
    assert float(d.max()) < 1e-9, np.sort(d)[-3:]
    weeds = np.array([[p.x, p.y] for p in row.plants if p.cls == "weed"])
    near, _ = cKDTree(weeds).query(live)
    assert np.mean(near < 0.025) > 0.8, np.round(near, 3)  # most reports are a weed's stem (the rest: leaf tips)
