"""LOWFS image-matching shear sensor: `optics` (Fresnel–Hankel shadow), `pupil` (camera
geometry), `library` (rendering and the cached image library), `photometry` (photon budget,
EMCCD), `matcher` (least squares, refinement, error estimate), `sensor` (the model behind
`ShearSensor`), `performance` (Monte Carlo used by scripts/lowfs_performance.py)."""
