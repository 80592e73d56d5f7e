# Both nodes (and the player) in one file: bonnbot-opt ros bringup --params examples/ros/bringup.yaml.
# Each node reads /** and its own section; the keys are explained in controller.yaml and localization.yaml.
/**:
  ros__parameters:
    platform:                   # one platform for every node (the player simulates the same one)
      model: kinematic
      heads: 4
    run:
      assign: joint
    frames:
      world: map
      odom: odom
      base: base_link
      spray: world              # odom: weeds placed and sprayed in odom with odometry/local (with a camera, below)
    # vo:                       # the nadir camera for visual odometry (localisation; the player renders it)
    #   image_topic: camera/image   # sensor_msgs/Image mono8, 320 x 180 by default (vo.width, vo.height)
    #   depth_topic: camera/depth   # 16UC1 mm, aligned, same stamp
controller:
  ros__parameters:
    tool:
      x: 0.0
      y: -0.65
    safety:
      odometry_timeout_s: 0.2
      drive_auto_reset: false
    controller:
      min_speed: 0.05
      diagnostics_rate: 1.0
localization:
  ros__parameters:
    gnss:
      antenna_x: 0.0
      antenna_y: 0.0
      heading_offset: 0.0
    localization:
      frequency: 0.0
detector:                       # bonnbot-opt ros bringup --detector (weeds from the camera; frames.spray: odom)
  ros__parameters:
    detector:
      name: stems               # stems | exg | fcn (fcn needs weights)
      image_topic: camera/color/image_raw   # sensor_msgs/Image rgb8/bgr8, 640 x 360
      odometry_topic: odometry/local
