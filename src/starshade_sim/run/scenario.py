"""Scenario files: ROS params YAML (`node_name: ros__parameters: {...}`), validated as a whole
before any process starts, so that a typo, a wrong type or an out-of-range value stops the run
with one line naming the key.

Besides one section per node, a scenario may hold `/**` (parameters applied to every node that
declares them, ROS's wildcard) and `dispersions` (the 3σ values of the per-run Monte Carlo
dispersions, read by the orchestrator only).
"""
from __future__ import annotations

import copy
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from starshade_env.config import PARAMS as ENV_PARAMS
from starshade_env.config import EnvConfig
from starshade_gnc.config import (
    ALLOCATOR_PARAMS,
    CONTROLLER_PARAMS,
    ESTIMATOR_PARAMS,
    AllocatorConfig,
    ControllerConfig,
    EstimatorConfig,
)
from starshade_msgs_py.interfaces import PLUGGABLE
from starshade_msgs_py.params import ParameterError, ParamSpec, flatten, validate
from starshade_msgs_py.plugins import load_plugin
from starshade_msgs_py.shell import NODE_SHELL_PARAMS
from starshade_msgs_py.topics import (
    NODE_ALLOCATOR,
    NODE_ATTITUDE,
    NODE_CONTROLLER,
    NODE_ENV,
    NODE_ESTIMATOR,
    NODE_RANGE,
    NODE_RECORDER,
    NODE_SHEAR,
)
from starshade_sensing.config import (
    ATTITUDE_PARAMS,
    RANGE_PARAMS,
    SHEAR_PARAMS,
    AttitudeSensorConfig,
    RangeConfig,
    ShearConfig,
)
from starshade_sim.run.dispersions import DISPERSION_PARAMS

WILDCARD = '/**'
DISPERSIONS = 'dispersions'
SCENARIOS_DIR = Path(__file__).resolve().parents[1] / 'scenarios'
DEFAULT_SCENARIO = SCENARIOS_DIR / 'worst_case.yaml'


class ScenarioError(ValueError):
    """A scenario cannot be used; the message names the file and the key."""


# Each node's core parameters and the core configuration whose `from_params` cross-checks them.
CORE_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    NODE_ENV: tuple(ENV_PARAMS), NODE_SHEAR: tuple(SHEAR_PARAMS), NODE_RANGE: tuple(RANGE_PARAMS),
    NODE_ATTITUDE: tuple(ATTITUDE_PARAMS), NODE_ESTIMATOR: tuple(ESTIMATOR_PARAMS),
    NODE_CONTROLLER: tuple(CONTROLLER_PARAMS), NODE_ALLOCATOR: tuple(ALLOCATOR_PARAMS),
    NODE_RECORDER: (),
}
CORE_CONFIGS: dict[str, Any] = {
    NODE_ENV: EnvConfig, NODE_SHEAR: ShearConfig, NODE_RANGE: RangeConfig, NODE_ATTITUDE: AttitudeSensorConfig,
    NODE_ESTIMATOR: EstimatorConfig, NODE_CONTROLLER: ControllerConfig, NODE_ALLOCATOR: AllocatorConfig,
}


def node_specs(node: str) -> tuple[ParamSpec, ...]:
    """Everything a node declares: its core's parameters and its shell's."""
    return (*CORE_SPECS[node], *NODE_SHELL_PARAMS.get(node, ()))


def dispersion_specs() -> tuple[ParamSpec, ...]:
    """The parameters of the scenario's `dispersions` section."""
    return DISPERSION_PARAMS


@dataclass
class Scenario:
    """A validated scenario. `raw[node]` holds the flattened parameters as written (wildcard
    entries distributed); `params(node)` gives the validated dict with defaults filled in."""
    source: str
    raw: dict[str, dict[str, Any]]

    def params(self, node: str) -> dict[str, Any]:
        """The resolved parameters of `node` (wildcard section, then the node's own)."""
        return validate(node_specs(node), self.raw.get(node, {}), where=node)

    def dispersions(self) -> dict[str, Any]:
        """The scenario's `dispersions` section (3σ values and switches)."""
        return validate(dispersion_specs(), self.raw.get(DISPERSIONS, {}), where=DISPERSIONS)

    def with_params(self, node: str, **values: Any) -> Scenario:
        """A copy with some parameters of one node (or of `dispersions`) replaced, revalidated."""
        return self.with_overrides([(node, key, value) for key, value in values.items()])

    def with_overrides(self, overrides: Iterable[tuple[str, str, Any]]) -> Scenario:
        """A copy with every (node, key, value) applied first and the whole validated once, so
        the order of the overrides never matters (inner and outer threshold moved together).

        Parameters
        ----------
        overrides : iterable of (str, str, Any)
            Node name (or `dispersions`), parameter name, new value.

        Returns
        -------
        Scenario
            The revalidated copy; raises ScenarioError for an unknown node or a refused value.
        """
        raw = copy.deepcopy(self.raw)
        for node, key, value in overrides:
            if node == WILDCARD:
                for taker in _wildcard_takers(self.source, key):
                    raw.setdefault(taker, {})[key] = value
                continue
            if node not in CORE_SPECS and node != DISPERSIONS:
                raise ScenarioError(f'{self.source}: {node}: unknown node (known: '
                                    f'{", ".join(sorted(CORE_SPECS))}, {WILDCARD}, {DISPERSIONS})')
            raw.setdefault(node, {})[key] = value
        return _checked(Scenario(self.source, raw))


def _checked(s: Scenario) -> Scenario:
    try:
        for node in CORE_SPECS:
            params = s.params(node)
            _cross_checks(node, params)
        s.dispersions()
    except ParameterError as e:
        raise ScenarioError(f'{s.source}: {e}') from None
    return s


def _cross_checks(node: str, params: dict[str, Any]) -> None:
    """Run each core's own consistency checks (from_params raises ParameterError)."""
    Config = CORE_CONFIGS.get(node)
    if Config is None:
        return
    try:
        Config.from_params(params)
        if node in PLUGGABLE:
            load_plugin(node, params['plugin'])
    except ParameterError as e:
        raise ParameterError(f'{node}.{e.key}', e.problem) from None


def parse_scenario(data: Any, source: str = '<scenario>') -> Scenario:
    """Validate a parsed YAML document (see module docstring)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(f'{source}: expected a mapping of node names to ros__parameters')
    known_nodes = set(CORE_SPECS)
    raw: dict[str, dict[str, Any]] = {}
    wildcard: dict[str, Any] = {}
    for node, section in data.items():
        if node not in known_nodes | {WILDCARD, DISPERSIONS}:
            raise ScenarioError(f'{source}: {node}: unknown node (known: {", ".join(sorted(known_nodes))}, '
                                f'{WILDCARD}, {DISPERSIONS})')
        if not isinstance(section, dict) or set(section) != {'ros__parameters'} \
                or not isinstance(section['ros__parameters'], dict):
            raise ScenarioError(f'{source}: {node}: expected exactly one key "ros__parameters" holding a mapping')
        values = flatten(section['ros__parameters'])
        if node == WILDCARD:
            wildcard = values
        else:
            raw[node] = values
    for key, value in wildcard.items():
        for n in _wildcard_takers(source, key):
            raw.setdefault(n, {}).setdefault(key, value)
    return _checked(Scenario(source, raw))


class _YamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader reading exponent floats without a dot (`1e-18`) as numbers, as YAML 1.2
    and ROS's own parameter-file parser do; PyYAML's YAML 1.1 resolver makes them strings."""


_YamlLoader.add_implicit_resolver('tag:yaml.org,2002:float',
                                  re.compile(r'^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$'),
                                  list('-+.0123456789'))


def load_yaml(text: str) -> Any:
    """Parse scenario YAML (a file, or a `--set` value): safe YAML with `1e-18` read as a number."""
    return yaml.load(text, Loader=_YamlLoader)


def parse_set(item: str) -> tuple[str, str, Any]:
    """A `--set NODE.KEY=VALUE` override as (node, key, value), VALUE parsed as scenario YAML.

    Raises
    ------
    ScenarioError
        When `item` is not of the form NODE.KEY=VALUE.
    """
    key, sep, value = item.partition('=')
    node, dot, name = key.partition('.')
    if not sep or not dot or not name:
        raise ScenarioError(f'--set {item}: expected NODE.KEY=VALUE')
    try:
        return node, name, load_yaml(value)
    except yaml.YAMLError:
        raise ScenarioError(f'--set {item}: the value is not valid YAML') from None


def _wildcard_takers(source: str, key: str) -> list[str]:
    """The nodes a `/**` parameter applies to: every node that declares it (ScenarioError if none)."""
    takers = [n for n in CORE_SPECS if any(s.name == key for s in node_specs(n))]
    if not takers:
        raise ScenarioError(f'{source}: {WILDCARD}.{key}: no node declares this parameter')
    return takers


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate a scenario file (default: the packaged worst-case scenario)."""
    path = Path(path) if path is not None else DEFAULT_SCENARIO
    if not path.is_file():
        raise ScenarioError(f'{path}: no such scenario file')
    try:
        data = load_yaml(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' (line {mark.line + 1})' if mark is not None else ''
        raise ScenarioError(f'{path}: not valid YAML{where}: {getattr(e, "problem", e)}') from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f'{path}: cannot read: {e}') from None
    return parse_scenario(data, str(path))


def _unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split('.')
        d = out
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = value
    return out


def write_params_file(path: Path, node_params: dict[str, dict[str, Any]]) -> None:
    """Write fully resolved per-node parameters as a ROS params file for `--params-file`. Floats
    stay floats (`0.0`, not `0`) so rclpy sees the declared types."""
    doc = {node: {'ros__parameters': _unflatten(_plain(p))} for node, p in node_params.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False, width=120))


def _plain(params: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in params.items():
        if hasattr(v, 'tolist'):
            v = v.tolist()
        if isinstance(v, (list, tuple)):
            v = list(v)
        out[k] = v
    return out
