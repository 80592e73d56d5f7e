"""Hardware interfaces (installed as ``bonnbot_opt.hardware``); nothing here knows about planning.

* :mod:`bonnbot_opt.hardware.dryve`: the igus dryve D1 driver (Modbus TCP gateway, CiA 402) — the
  :class:`~bonnbot_opt.hardware.dryve.Axis` API — and its emulator
  (:func:`~bonnbot_opt.hardware.dryve.run_in_thread`, ``bonnbot-opt emulator``).
* :mod:`bonnbot_opt.hardware.valves`: spray valve banks with opening-latency compensation
  (:class:`~bonnbot_opt.hardware.valves.SimulatedValveBank`,
  :class:`~bonnbot_opt.hardware.valves.GpioValveBank`).

Sub-modules are imported on use, so ``import bonnbot_opt.hardware`` stays cheap.
"""
