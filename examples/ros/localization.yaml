# Parameters of the localisation node (bonnbot-opt ros localization --ros-args --params-file localization.yaml).
# Live: ekf.sigma_*, ekf.scale_rw, ekf.gate_prob, ekf.gating, gnss.use_fix_covariance, gnss.min_status,
# gnss.antenna_x/y, gnss.heading_offset, localization.diagnostics_rate; all others are read-only.
localization:
  ros__parameters:
    frames:
      world: map
      odom: odom
      base: base_link
    gnss:
      datum_latitude: 50.6245   # deg: origin of the world frame's tangent plane (ENU)
      datum_longitude: 6.992
      datum_altitude: 180.0
      heading_type: imu         # gnss/heading as sensor_msgs/Imu orientation (or float64)
      antenna_x: 0.0            # m: the position antenna on base_link (forward)
      antenna_y: 0.0            # m (left)
      heading_offset: 0.0       # rad: measured heading minus base_link's yaw
      min_status: 0             # lowest NavSatFix status accepted (0: STATUS_FIX)
    ekf:
      sigma_pos: 0.028          # m, per axis, when a fix carries no covariance
      gating: true
    localization:
      frequency: 0.0            # Hz; 0: one odometry/filtered per wheel odometry message
    vo:                         # visual odometry (DESIGN §8, §12); image_topic "" = no camera
      image_topic: ""           # sensor_msgs/Image mono8 (rgb8/bgr8 converted), vo.width x vo.height
      depth_topic: ""           # 16UC1 mm or 32FC1 m, aligned, paired by header.stamp ("": no depth)
      width: 320
      height: 180
      view_width_m: 1.4         # m seen across the image at height_m
      height_m: 0.78            # m above the ground (nominal; depth measures it)
      mount_x: 0.7              # m ahead of base_link
      timeout_s: 0.5            # s without a registered frame: diagnostics error, odometry/local withheld
