"""Lab gait recordings -> bags of the topic contract (``ankle_import``, docs/real_data.md).

* readers, one module per format, in a registry (:mod:`.readers`): :mod:`.c3dfile` (C3D markers,
  force plates, analogs, events), :mod:`.opensim` (``.mot``/``.sto`` IK and GRF, also gzipped),
  :mod:`.xsens` (MT Manager text exports); each returns a :class:`.recording.Recording`.
* :mod:`.datasets`: which files make one trial and what its dataset says about it.
* derivations on the output grid: :mod:`.kinematics` (landmarks, sagittal angles),
  :mod:`.loads` (GRF per foot, contact, body mass), :mod:`.imu` (the two /imu values),
  :mod:`.signals` (filters, resampling, EMG envelope).
* :mod:`.build` assembles one trial (an :class:`ankle_sim.trial.Trial` + its JSON sidecar),
  :mod:`.cli` is ``ankle_import``, :mod:`.plot` draws a bag against its sources.
"""
