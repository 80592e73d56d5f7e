"""The lossy link (DESIGN §17.3): its rates are what it was given, a reordered message is overtaken, the in-order
ones keep their order, and a seed repeats the run."""

from __future__ import annotations

import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.ros.lossy_link import LinkRates, LossyLink, parse_spec, pose_checks, with_clean


def _run(seed: int, n: int = 20_000, rates: LinkRates | None = None) -> tuple[LossyLink, list[int]]:
    link = LossyLink(rates or LinkRates(), seed)
    got: list[int] = []
    for k in range(n):
        link.offer(k, 0.02 * k)  # 50 Hz, like the odometry
        got += link.due(0.02 * k)
    got += link.due(1e9)
    return link, got


def test_rates_order_and_reproducibility():
    link, got = _run(1)
    fates = [f for _, _, f in link.log]
    n = 20_000
    assert abs(fates.count("lost") / n - 0.10) < 0.01
    assert abs(fates.count("duplicated") / (n - fates.count("lost")) - 0.05) < 0.008
    assert abs(fates.count("reordered") / (n - fates.count("lost")) - 0.05) < 0.008
    reordered = {k for _, k, f in link.log if f == "reordered"}
    in_order = [k for k in dict.fromkeys(got) if k not in reordered]  # first copies, without the held-back ones
    assert in_order == sorted(in_order)
    pos = {k: i for i, k in reversed(list(enumerate(got)))}  # first delivery of each
    overtaken = sum(1 for k in reordered if any(pos.get(j, -1) < pos[k] for j in (k + 1, k + 2)))
    assert overtaken == len(reordered)  # each held back past the next message
    assert len(got) == n - fates.count("lost") + fates.count("duplicated")
    assert _run(1)[1] == got and _run(2)[1] != got


def test_delays_stay_in_their_range_for_in_order_messages():
    link = LossyLink(LinkRates(0.0, 0.0, 0.0, (0.05, 0.1)), 3)
    link.offer("a", 0.0)
    assert link.due(0.049) == [] and 0.05 <= link.next_due() <= 0.1
    assert link.due(0.1) == ["a"]


@pytest.mark.parametrize(("kwargs", "field"), [({"loss": 1.5}, "loss"), ({"reorder": -0.1}, "reorder"),
                                               ({"delay_s": (0.2, 0.1)}, "delay_s")])
def test_bad_rates_are_refused_in_one_line(kwargs, field):
    with pytest.raises(InvalidInputError, match=f"^{field}: "):
        LinkRates(**kwargs)


def test_counts_sum_the_fates():
    link, got = _run(3, 5_000)
    c = link.counts
    fates = [f for _, _, f in link.log]
    assert c["sent"] == 5_000 and c["dropped"] == fates.count("lost")
    assert c["duplicated"] == fates.count("duplicated") and c["reordered"] == fates.count("reordered")
    assert c["delivered"] == len(got) and 0 < c["delayed"] <= len(got)


def test_the_spec_reads_every_field_and_names_a_bad_one():
    rates, seed = parse_spec("loss=0.1,dup=0.05,reorder=0.02,delay=0-0.2,seed=7")
    assert rates == LinkRates(0.1, 0.05, 0.02, (0.0, 0.2)) and seed == 7
    assert parse_spec("delay=0.05")[0].delay_s == (0.05, 0.05) and parse_spec("loss=0")[1] == 0
    for text, field in (("dup=2", "--lossy dup"), ("delay=0.3-0.1", "--lossy delay"), ("loss=x", "--lossy loss"),
                        ("jitter=1", "--lossy"), ("loss", "--lossy")):
        with pytest.raises(InvalidInputError) as exc:
            parse_spec(text)
        assert exc.value.field == field, (text, str(exc.value))


def test_pose_checks_catch_a_stale_opening_and_an_out_of_order_pose_taken():
    delivered = [(0.10, 0.05), (0.12, 0.10), (0.20, 0.08), (0.30, 0.25)]  # the third is older than the second
    ok = pose_checks([0.15, 0.35], delivered, 0.2, dropped_by_controller=1, received_by_controller=4)
    assert ok["fresh_pose_at_every_opening"]["ok"] and ok["out_of_order_dropped"]["ok"], ok
    assert ok["out_of_order_dropped"]["delivered_not_newer"] == 1
    taken = pose_checks([0.15], delivered, 0.2, dropped_by_controller=0, received_by_controller=4)
    assert not taken["out_of_order_dropped"]["ok"]  # the controller took the older pose
    missed = pose_checks([0.15], delivered, 0.2, dropped_by_controller=0, received_by_controller=3)
    assert missed["out_of_order_dropped"]["ok"]  # one never reached it: either way
    stale = pose_checks([0.15, 0.60], delivered, 0.2, dropped_by_controller=1, received_by_controller=4)
    assert not stale["fresh_pose_at_every_opening"]["ok"] and stale["fresh_pose_at_every_opening"]["late"] == 1
    before = pose_checks([0.05], delivered, 0.2, dropped_by_controller=1, received_by_controller=4)
    assert not before["fresh_pose_at_every_opening"]["ok"]  # an opening before any pose
    assert not pose_checks([], delivered, 0.2, 1, 4)["fresh_pose_at_every_opening"]["ok"]  # nothing sprayed
    assert not pose_checks([0.15], delivered, float("nan"), 1, 4)["out_of_order_dropped"]["ok"]  # no timeout known


def test_with_clean_puts_both_hits_side_by_side():
    rep = with_clean({"hit": 40, "weeds": 80, "checks": {"ok": True}}, {"hit": 50, "weeds": 80, "sprays": 90})
    assert rep["hits_lossy_vs_clean"] == {"lossy": 40, "clean": 50, "difference": -10}
    assert rep["clean"]["sprays"] == 90 and rep["checks"] == {"ok": True}
