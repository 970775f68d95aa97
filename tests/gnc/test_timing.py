"""Step timings of the GNC cores against the performance budget (issue 5): estimator step ≤ 50 µs,
controller step without a burn ≤ 20 µs, allocation ≤ 5 ms per burn. Each figure is the best of
several batch means of process CPU time (time.process_time), so that other load on a shared
machine does not decide the result; run with -s to see the numbers."""
import math
import time

import numpy as np

from starshade_gnc.allocator import ThrustAllocator
from starshade_gnc.config import (ALLOCATOR_PARAMS, CONTROLLER_PARAMS, ESTIMATOR_PARAMS, AllocatorConfig,
                                  ControllerConfig, EstimatorConfig)
from starshade_gnc.deadband import DeadbandController
from starshade_gnc.estimator import Estimator
from starshade_msgs_py.params import validate
from starshade_msgs_py.types import (NS_PER_S, Attitude, DeltaVCommand, RangeMeasurement, ShearMeasurement,
                                     StateEstimate)
from scipy.spatial.transform import Rotation


def best_batch_mean(fn, items, batches=5):
    """Best mean CPU time per call (s) over `batches` passes through `items`."""
    best = math.inf
    for _ in range(batches):
        t0 = time.process_time()
        for it in items:
            fn(it)
        best = min(best, (time.process_time() - t0) / len(items))
    return best


def test_estimator_step_time():
    rng = np.random.default_rng(0)
    n = 400
    inputs = []
    for k in range(1, 5 * n + 1):
        # Shear and range with different tags (two propagations and two updates per tick).
        sh = ShearMeasurement((k - 1) * NS_PER_S + 3_000_000, rng.normal(0, 0.1, 2), np.eye(2) * 0.01)
        rg = RangeMeasurement((k - 1) * NS_PER_S - 370_000_000, 38.8e6 + rng.normal(0, 167.0), 167.0 ** 2)
        inputs.append((k * NS_PER_S, sh, rg))
    est = Estimator(EstimatorConfig.from_params(validate(ESTIMATOR_PARAMS, {'initial.position_m': [0.0, 0.0, 38.8e6]})))
    it = iter(inputs)

    def step(_):
        t, sh, rg = next(it)
        est.step(t, sh, rg, None)
    per = best_batch_mean(step, range(n))
    print(f'estimator step: {per * 1e6:.1f} µs')
    assert per <= 50e-6


def test_controller_step_time_without_burn():
    ctl = DeadbandController(ControllerConfig.from_params(validate(CONTROLLER_PARAMS, {})))
    ests = [StateEstimate(k * NS_PER_S, np.array([0.1, -0.2, 38.8e6]), np.array([1e-3, 2e-3, 0.01]),
                          np.array([0.0, -15e-6, 11e-6]), np.eye(9)) for k in range(2000)]
    per = best_batch_mean(lambda e: ctl.step(e), ests)
    print(f'controller step (no burn): {per * 1e6:.1f} µs')
    assert per <= 20e-6


def test_allocation_time_per_burn():
    alloc = ThrustAllocator(AllocatorConfig.from_params(validate(ALLOCATOR_PARAMS, {})))
    cases = []
    for k in range(60):
        ph = 0.37 * k
        dv = 9e-3 * np.array([math.cos(ph), math.sin(ph), 0.3 * math.sin(3 * ph)])
        att = Attitude(k * NS_PER_S, Rotation.from_euler('zx', [ph, 0.017]).as_quat(),
                       np.array([0.0, 0.0, math.radians(2.0)]))
        cases.append((DeltaVCommand(k * NS_PER_S, dv), att))
    per = best_batch_mean(lambda c: alloc.step(*c), cases, batches=3)
    worst = 0.0
    for c in cases:
        t0 = time.process_time()
        alloc.step(*c)
        worst = max(worst, time.process_time() - t0)
    print(f'allocation per burn: mean {per * 1e3:.2f} ms, worst {worst * 1e3:.2f} ms')
    assert per <= 5e-3
