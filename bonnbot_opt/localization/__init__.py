"""Localisation: simulated wheel odometry and dual-antenna GNSS, NMEA GGA/HDT in and out, and the EKF.

- :mod:`~bonnbot_opt.localization.sensors` — :func:`simulate_trajectory`, :func:`simulate_odometry`,
  :func:`simulate_gnss` and their logs (world frame: local ENU tangent plane, m; yaw rad CCW from east);
- :mod:`~bonnbot_opt.localization.nmea` — :class:`LocalTangentPlane`, :func:`write_nmea`, :func:`read_nmea`;
- :mod:`~bonnbot_opt.localization.ekf` — :class:`PoseEKF` (filterpy reference / fast back-end),
  :func:`run_ekf`, NEES/NIS helpers.
"""
