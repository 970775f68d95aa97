"""Parameters of the node shells (lockstep, fault injection), as opposed to those of the cores.
Kept here, without rclpy, so the orchestrator can validate a scenario before any node starts."""
from __future__ import annotations

from .params import ParamSpec
from .topics import (
                     NODE_ALLOCATOR,
                     NODE_ATTITUDE,
                     NODE_CONTROLLER,
                     NODE_ENV,
                     NODE_ESTIMATOR,
                     NODE_RANGE,
                     NODE_RECORDER,
                     NODE_SHEAR,
)

_READY = ParamSpec('ready_period_s', 0.05, 'wall-clock period of the start-up "ready" check and report (s)',
                   minimum=0.01, maximum=10.0)
# Every node: off, it takes input only from the publisher the graph assigns to each topic.
_FAULT_INJECTOR = ParamSpec('accept_fault_injector', False,
                            'also take messages from scripts/inject_fault.py (node `fault_injector`), for fault '
                            'injection; off: any publisher but the one the graph assigns to a topic is rejected '
                            '(`foreign publisher`). Set it for every node with `--set /**.accept_fault_injector=true`')

def _plugin(default: str, protocol: str) -> ParamSpec:
    return ParamSpec('plugin', default, f'core class, module:Class, satisfying starshade_msgs_py.interfaces.{protocol} '
                                        'and built from the node\'s config (the seeds\' core by default)')


SENSOR_FAULTS: tuple[ParamSpec, ...] = (
    ParamSpec('fault.drop_fraction', 0.0, 'fault injection: fraction of ticks whose message is not published',
              minimum=0.0, maximum=1.0),
    ParamSpec('fault.seed_stream', 'faults', 'random stream name of the fault injector'),
)

NODE_SHELL_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    NODE_ENV: (
        ParamSpec('duration_s', 3600.0, 'sim time to run (s); the run ends after this many 1 s ticks',
                  minimum=1.0, maximum=30 * 86400.0),
        ParamSpec('lockstep.timeout_s', 5.0,
                  'wall time to wait for the allocator\'s command before coasting a tick without a burn (s)',
                  minimum=0.01, maximum=600.0, live=True),
        ParamSpec('lockstep.start_timeout_s', 60.0,
                  'wall time to wait for every node to report ready before giving up (s)', minimum=1.0,
                  maximum=3600.0),
        ParamSpec('schedule.sets', '[]',
                  'live parameter sets to make before publishing a tick, as JSON [[tick, node, key, value], ...] '
                  '(run_formation.py --set-at): the tick is held until every node acknowledged its set'),
        ParamSpec('realtime', False, 'pace ticks to the wall clock at 1 Hz (for watching with topic echo)'),
        ParamSpec('lockstep.hold_path', '',
                  'file whose presence holds the lockstep before the next tick (the orchestrator restarting '
                  'a node that must not miss a tick: the file names it); the tick goes out once that node '
                  'reported ready again, and the environment removes the file; empty = never held'),
        ParamSpec('wait_for_nodes', [NODE_SHEAR, NODE_RANGE, NODE_ATTITUDE, NODE_ESTIMATOR, NODE_CONTROLLER,
                                     NODE_ALLOCATOR, NODE_RECORDER],
                  'nodes whose ready report starts tick 0'),
        _READY,
        _FAULT_INJECTOR,
    ),
    NODE_SHEAR: (*SENSOR_FAULTS, _READY, _FAULT_INJECTOR),
    NODE_RANGE: (*SENSOR_FAULTS, _READY, _FAULT_INJECTOR),
    NODE_ATTITUDE: (_READY, _FAULT_INJECTOR),
    NODE_ESTIMATOR: (
        ParamSpec('input_timeout_s', 1.0,
                  'wall time to wait for a tick\'s shear and range messages before estimating without them (s)',
                  minimum=0.001, maximum=600.0, live=True),
        ParamSpec('restore.stamp_ns', -1, 'restart from a published estimate at this sim time (ns); -1 = no',
                  minimum=-1),
        ParamSpec('restore.position_m', [0.0, 0.0, 0.0], 'restored position estimate, F (m)', length=3),
        ParamSpec('restore.velocity_mps', [0.0, 0.0, 0.0], 'restored velocity estimate, F (m/s)', length=3),
        ParamSpec('restore.acceleration_mps2', [0.0, 0.0, 0.0], 'restored acceleration estimate, F (m/s²)',
                  length=3),
        ParamSpec('restore.covariance', [0.0] * 81,
                  'restored 9x9 covariance, row-major [p, v, a] (the published blocks)', length=81),
        ParamSpec('restore.burn_stamp_ns', -1,
                  'with restore: stamp (ns) of a burn command the restored estimate does not include yet; -1 = none',
                  minimum=-1),
        ParamSpec('restore.burn_delta_v_mps', [0.0, 0.0, 0.0], 'that burn command\'s Δv, F (m/s)', length=3),
        ParamSpec('restore.state', '',
                  'with restore: the values of the filter\'s last `state` event (JSON object): the Δv scale '
                  'and the covariance between the blocks; empty = none'),
        _plugin('starshade_gnc.estimator:Estimator', 'EstimatorCore'),
        _READY,
        _FAULT_INJECTOR,
    ),
    NODE_CONTROLLER: (
        ParamSpec('restore.state', '',
                  'restarted after a crash: the controller state the graph last published (JSON object: '
                  'last_burn_s from its last burn, dv_scale and calibrating from its last `state` event); '
                  'empty = a fresh controller'),
        _plugin('starshade_gnc.deadband:DeadbandController', 'ControllerCore'),
        _READY,
        _FAULT_INJECTOR,
    ),
    NODE_ALLOCATOR: (_plugin('starshade_gnc.allocator:ThrustAllocator', 'AllocatorCore'), _READY, _FAULT_INJECTOR),
    NODE_RECORDER: (
        ParamSpec('bag_path', '', 'directory of the rosbag2 bag to write; empty = do not write a bag'),
        ParamSpec('storage', 'mcap', 'bag storage plugin', choices=('mcap', 'sqlite3')),
        ParamSpec('formation_distance_m', 38.8e6, 'nominal LOS distance d for the longitudinal error (m)',
                  minimum=1.0),
        ParamSpec('targeting_radius_m', 0.7, 'deadband targeting radius R for the ideal drift 4√(R/a) (m)',
                  minimum=1e-3),
        ParamSpec('stats_path', '', 'JSON file for the run statistics the orchestrator summarises'),
        ParamSpec('resume', False, 'restarted after a crash: continue the bag in a new split file and the '
                  'statistics from the files already written'),
        ParamSpec('foxglove_port', -1, 'serve every topic live to Foxglove on ws://localhost:PORT from this node '
                  '(0: any free port, logged); -1 = off', minimum=-1, maximum=65535),
        _READY,
        _FAULT_INJECTOR,
    ),
}
