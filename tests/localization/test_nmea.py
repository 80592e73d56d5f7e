"""NMEA GGA/HDT out and in (pynmea2) with the local tangent plane: a written log replays to the same fixes;
malformed input gives one clear line naming the file and line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bonnbot_opt.errors import InvalidInputError
from bonnbot_opt.localization.nmea import (
    LocalTangentPlane,
    heading_deg_to_yaw,
    parse_sentences,
    read_nmea,
    to_sentences,
    write_nmea,
    yaw_to_heading_deg,
)
from bonnbot_opt.localization.sensors import GnssConfig, GnssLog, simulate_gnss, simulate_trajectory, wrap_angle


def test_tangent_plane_round_trip_and_scale():
    ltp = LocalTangentPlane(50.0, 7.0, 100.0)
    e, n, u = np.array([0.0, 12.3, -250.0]), np.array([0.0, -4.5, 980.0]), np.array([0.0, 0.0, 1.5])
    lat, lon, alt = ltp.to_geodetic(e, n, u)
    e2, n2, u2 = ltp.to_enu(lat, lon, alt)
    np.testing.assert_allclose([e2, n2, u2], [e, n, u], atol=1e-4)
    # one arc-second of latitude is about 30.9 m
    _, dn, _ = ltp.to_enu(50.0 + 1 / 3600, 7.0, 100.0)
    assert dn == pytest.approx(30.9, abs=0.1)


def test_heading_conventions():
    assert yaw_to_heading_deg(0.0) == pytest.approx(90.0)  # east
    assert yaw_to_heading_deg(math.pi / 2) == pytest.approx(0.0)  # north
    assert heading_deg_to_yaw(180.0) == pytest.approx(-math.pi / 2)


def test_written_log_replays_to_the_same_fixes(tmp_path):
    rng = np.random.default_rng(0)
    traj = simulate_trajectory(6.0, 0.5, rng=rng, start=(3.0, -2.0, 0.4))
    g = simulate_gnss(traj, GnssConfig(), rng)
    path = write_nmea(tmp_path / "log.nmea", g)
    r = read_nmea(path, time_origin_s=36000.0)  # the writer starts at 10:00:00
    assert len(r) == len(g)
    np.testing.assert_allclose(r.x, g.x, atol=1e-3)
    np.testing.assert_allclose(r.y, g.y, atol=1e-3)
    np.testing.assert_allclose(r.t, g.t, atol=1.5e-3)
    assert np.max(np.abs(wrap_angle(r.heading - g.heading))) < 1e-4
    assert (r.quality == 4).all()


def test_invalid_fix_and_foreign_sentences():
    g = GnssLog(t=np.array([0.0, 0.1]), x=np.array([1.0, 2.0]), y=np.array([0.0, 0.0]),
                heading=np.array([np.nan, 0.0]), quality=np.array([0, 4]))
    lines = to_sentences(g)
    lines.insert(1, "$GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1*39")
    r = parse_sentences(lines)
    assert np.isnan(r.x[0]) and r.x[1] == pytest.approx(2.0, abs=1e-3)
    assert np.isnan(r.heading[0]) and r.heading[1] == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("bad", [
    "$GNGGA,100000.08,5037.4700042,N,00659.5200086,E,4,14,0.8,180.000,M,47.0,M,1.0,0000*52",  # checksum
    "this is not nmea",
    "$GNGGA,1000xx.08,5037.47,N,00659.52,E,4,14,0.8,180.0,M,47.0,M,1.0,0000",  # bad time field
])
def test_malformed_sentence_names_the_line(tmp_path, bad):
    good = to_sentences(GnssLog(t=np.array([0.0]), x=np.array([0.0]), y=np.array([0.0]),
                                heading=np.array([0.1]), quality=np.array([4])))
    p = tmp_path / "bad.nmea"
    p.write_text("\n".join(good + [bad]) + "\n")
    with pytest.raises(InvalidInputError) as exc:
        read_nmea(p)
    msg = str(exc.value)
    assert f"{p}:3" in msg and "\n" not in msg


def test_missing_and_empty_logs(tmp_path):
    with pytest.raises(InvalidInputError, match="file not found"):
        read_nmea(tmp_path / "nope.nmea")
    (tmp_path / "empty.nmea").write_text("")
    with pytest.raises(InvalidInputError, match="no GGA"):
        read_nmea(tmp_path / "empty.nmea")
