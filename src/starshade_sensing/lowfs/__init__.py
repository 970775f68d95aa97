"""LOWFS image-matching shear sensor (docs/lowfs.md).

Modules: `bands` (science and sensing bands),
`occulter` (the optimised occulter per band by linear programming, cached profiles), `optics`
(its sensed out-of-band shadow), `pupil` (camera geometry), `library` (rendering and the cached
image library), `photometry` (photon budget, EMCCD), `matcher` (least squares, refinement, error
estimate), `sensor` (the model behind `ShearSensor`), `performance` (Monte Carlo and analytic
precision used by scripts/lowfs_performance.py).
"""
