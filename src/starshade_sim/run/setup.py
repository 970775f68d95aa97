"""Setting up one run: scenario + seed → every node's resolved, validated parameters (the drawn
per-run dispersions included) and the environment core built from them at t = 0."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from starshade_env.config import EnvConfig
from starshade_env.environment import Environment
from starshade_msgs_py.params import component_rng, validate
from starshade_msgs_py.topics import GRAPH_NODES, NODE_ALLOCATOR, NODE_ENV, NODE_ESTIMATOR
from starshade_sim.run import dispersions
from starshade_sim.run.scenario import Scenario, node_specs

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
            'formation_frame_icrf': {axis: [float(x) for x in row]
                                     for axis, row in zip('xyz', np.asarray(env.formation_frame_icrf))},
            'dispersions': self.drawn,
        }


def prepare_run(scenario: Scenario, seed: int, duration_s: float) -> RunSetup:
    """Resolve and validate every node's parameters for `seed` and build the environment core."""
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
    drawn = {**draw.node_params, NODE_ESTIMATOR: draw.initial_estimate_params(env.truth())}
    params[NODE_ESTIMATOR].update(drawn[NODE_ESTIMATOR])
    params = {node: validate(node_specs(node), p, where=node) for node, p in params.items()}
    return RunSetup(int(seed), float(duration_s), params, drawn, env)
