"""Perception for field monitoring: synthetic nadir imagery, detectors, DR/IoU trackers, counting metrics.

Modules:

- :mod:`~bonnbot_opt.perception.camera` — :class:`PinholeCamera` (D455 at 0.78 m, nadir; world ↔ image);
- :mod:`~bonnbot_opt.perception.synth` — :func:`generate_row` / :class:`RowConfig` / :class:`SyntheticRow`
  (RGB + depth frames at 15 Hz, ground truth, odometry and GNSS);
- :mod:`~bonnbot_opt.perception.dataset` — :func:`write_dataset` / :func:`load_dataset` (SB20 layout);
- :mod:`~bonnbot_opt.perception.types` — :class:`Detection`, the :class:`Detector` protocol, the image check
  (what every detector, the data set reader, the trackers and the metrics share);
- :mod:`~bonnbot_opt.perception.detectors` — :func:`make_detector` (``exg``, ``fcn``, ``maskrcnn``) and the
  :class:`SimulatedDetector` (``oracle``);
- :mod:`~bonnbot_opt.perception.fcn` — the small FCN and its detector;
- :mod:`~bonnbot_opt.perception.training` — :func:`train_fcn` on an SB20-layout data set;
- :mod:`~bonnbot_opt.perception.tracking` — :class:`Tracker` (``dr`` / ``iou``);
- :mod:`~bonnbot_opt.perception.metrics` — NAE, R², detection precision/recall;
- :mod:`~bonnbot_opt.perception.pipeline` — :func:`process_row`, :func:`process_dataset`, and
  :func:`detect_weeds_world` (weeds in the world frame with the EKF pose, for the planner);
- :mod:`~bonnbot_opt.experiments.monitoring` — the ``monitoring`` experiment.
"""
