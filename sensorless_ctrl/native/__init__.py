"""Compiled parts below both engines: the C toolchain, the plant's compiled part, and the Python engine's plant in C.

- :mod:`~sensorless_ctrl.native.batched_c`: C compilation and linking of CasADi functions over
  lanes (one error mapping for every compile).
- :mod:`~sensorless_ctrl.native.plant_part`: the plant's compiled part, its cache keys, locks
  and the cache folder, which the compiled engine links into every law's library.
- :mod:`~sensorless_ctrl.native.plant_step`: the Python engine's plant stepped in C, one call a sample.

Nothing here imports an engine: the Python loop (:mod:`sensorless_ctrl.simulate`) and the
compiled engine (:mod:`sensorless_ctrl.engine`) both sit above.
"""
