"""The virtual Sensor Unit: analytic scenarios, simulated IMU and blob cameras, wire protocol v1.

- :class:`sim.sensor_unit.SensorUnitSim` ``(rig, scenario, seed, options)``: ``chunks()``, ``generate()``,
  ``switch_scenario()``
- :class:`sim.options.SimOptions`, :class:`sim.options.Occlusion`
- :data:`sim.trajectories.SCENARIOS` (name -> factory ``(rig, rng) -> trajectory``)
- :class:`sim.truth.Truth`, :func:`sim.truth.read_truth_csv`
- :class:`sim.pty_stream.PtyStreamer` (a pseudo-terminal serial port)
"""
