"""Setting up one run: scenario + seed → every node's resolved, validated parameters (the drawn
per-run dispersions included) and the environment core built from them at t = 0."""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from starshade_env.config import EnvConfig
from starshade_env.environment import Environment
from starshade_msgs_py import jsonio
from starshade_msgs_py.epoch import tdb_jd_to_utc
from starshade_msgs_py.live import LiveParameters
from starshade_msgs_py.params import component_rng, validate
from starshade_msgs_py.stamps import NS_PER_S
from starshade_msgs_py.topics import GRAPH_NODES, NODE_ALLOCATOR, NODE_ENV, NODE_ESTIMATOR
from starshade_sim.run import dispersions
from starshade_sim.run.scenario import CORE_CONFIGS, Scenario, ScenarioError, node_specs

NOMINAL_MASS_KEY = 'burn.nominal_mass_kg'


@dataclass
class RunSetup:
    """Everything that defines a run: resolved, validated parameters of every node (including the
    drawn per-run dispersions and the seed) and the environment core built from them at t = 0."""
    seed: int
    duration_s: float
    node_params: dict[str, dict[str, Any]]
    drawn: dict[str, dict[str, Any]]    # the per-run values drawn for this seed, by node
    environment: Environment    # not yet stepped

    @property
    def epoch_ros_ns(self) -> int:
        """ROS time (ns since 1970-01-01 UTC) of sim time 0: the offset of every stamp published."""
        return int(self.node_params[NODE_ENV]['epoch_ros_ns'])

    @property
    def ticks(self) -> int:
        """Number of 1 s ticks of the run."""
        return int(round(self.duration_s))

    def run_info(self) -> dict[str, Any]:
        """The set-up part of summary.json: seed, duration, epoch, frame, drawn dispersions."""
        env = self.environment
        return {
            'seed': self.seed,
            'duration_s': self.duration_s,
            'epoch_tdb_jd': float(env.epoch_tdb_jd),
            'epoch_utc': tdb_jd_to_utc(env.epoch_tdb_jd)[0],
            'formation_frame_icrf': {axis: [float(x) for x in row]
                                     for axis, row in zip('xyz', np.asarray(env.formation_frame_icrf))},
            'dispersions': self.drawn,
            'parameter_schedule': jsonio.loads(self.node_params[NODE_ENV][SCHEDULE_KEY]),
        }


SCHEDULE_KEY = 'schedule.sets'      # the environment's parameter holding the --set-at schedule


def live_parameters(node_params: dict[str, dict[str, Any]]) -> dict[str, LiveParameters]:
    """Every node's live parameters as the node shells hold them (same specs, same config
    factory), for the in-process loop and for checking a schedule."""
    return {node: LiveParameters(node, node_specs(node), p, _config_factory(node)) for node, p in node_params.items()}


def _config_factory(node: str) -> Callable[[dict[str, Any]], Any] | None:
    if node == NODE_ENV or node not in CORE_CONFIGS:    # the environment has no live core parameter
        return None
    return CORE_CONFIGS[node].from_params


def build_schedule(node_params: dict[str, dict[str, Any]], ticks: int,
                   sets: Sequence[tuple[float, str, str, Any]]) -> list[list[Any]]:
    """Check a --set-at schedule the way the nodes will, in time order, before any node starts.

    Parameters
    ----------
    node_params : dict
        Every node's resolved start-up parameters.
    ticks : int
        The run's number of 1 s ticks; a set goes at a whole second in 1 .. ticks − 1.
    sets : sequence of (time s, node, key, value)

    Returns
    -------
    list of [tick, node, key, value]
        The schedule with values coerced to their declared types (the environment's
        `schedule.sets`); ScenarioError names the first set refused and why. The sets of one
        node at one tick are checked and applied together (an atomic set), so their order
        never matters.
    """
    live = live_parameters(node_params)
    grouped: dict[tuple[int, str], dict[str, Any]] = {}
    for t_s, node, key, value in sets:
        where = f'--set-at {t_s:g} {node}.{key}'
        if t_s != round(t_s) or not 1 <= t_s < ticks:
            raise ScenarioError(f'{where}: the time must be a whole second from 1 to {ticks - 1}')
        if node not in live:
            raise ScenarioError(f'{where}: unknown node')
        grouped.setdefault((int(t_s), node), {})[key] = value
    out = []
    for (tick, node), updates in sorted(grouped.items()):
        reason = live[node].propose(updates)     # one node's sets of one tick go together
        if reason is not None:
            raise ScenarioError(f'--set-at {tick} {node}: {reason}')
        out += [[tick, node, key, live[node].current(key)] for key in updates]
        live[node].apply(tick * NS_PER_S)
    return out


def prepare_run(scenario: Scenario, seed: int, duration_s: float,
                set_at: Sequence[tuple[float, str, str, Any]] = ()) -> RunSetup:
    """Resolve and validate every node's parameters for `seed` and build the environment core;
    `set_at` (time s, node, key, value) schedules live parameter sets (see `build_schedule`)."""
    params = {node: scenario.params(node) for node in GRAPH_NODES}
    if NOMINAL_MASS_KEY not in scenario.raw.get(NODE_ESTIMATOR, {}):
        # The estimator's Δv-scale prior is the mass knowledge relative to the spacecraft's mass:
        # the mass the flight software knows (dry + known propellant), unless the scenario sets it.
        alloc = params[NODE_ALLOCATOR]
        params[NODE_ESTIMATOR][NOMINAL_MASS_KEY] = float(alloc['mass.dry_kg'] + alloc['mass.propellant_kg'])
    draw = dispersions.draw(scenario.dispersions(), seed)
    for node, values in draw.node_params.items():
        params[node].update(values)
    for node in GRAPH_NODES:
        params[node]['seed'] = int(seed)
    params[NODE_ENV]['duration_s'] = float(duration_s)
    env = Environment(EnvConfig.from_params(params[NODE_ENV]), component_rng(seed, NODE_ENV))
    # Every stamp on the wire is ROS time: the scenario epoch's UTC instant plus sim time.
    epoch_ros_ns = tdb_jd_to_utc(env.epoch_tdb_jd)[1]
    for node in GRAPH_NODES:
        params[node]['epoch_ros_ns'] = epoch_ros_ns
    drawn = {**draw.node_params, NODE_ESTIMATOR: draw.initial_estimate_params(env.truth())}
    params[NODE_ESTIMATOR].update(drawn[NODE_ESTIMATOR])
    params = {node: validate(node_specs(node), p, where=node) for node, p in params.items()}
    params[NODE_ENV][SCHEDULE_KEY] = jsonio.dumps(build_schedule(params, int(round(duration_s)), set_at))
    return RunSetup(int(seed), float(duration_s), params, drawn, env)
