"""`ros2 topic echo` and `ros2 topic list` for machines without the ros2 CLI (it does not install
from PyPI). Output is kept identical to the CLI's so that people can switch between both:

- echo: each message as block YAML produced the way rosidl_runtime_py's `message_to_yaml` does
  it (fields in declaration order, nested mappings, sequences as `- item` lists, PyYAML float
  formatting such as `1.0e-05`, `.nan`, `.inf`), followed by a `---` line. Like the CLI, arrays,
  byte strings and strings longer than `--truncate-length` (default 128) are cut and end with a
  `'...'` item; `--full-length` prints everything. None of this project's messages is that long.
  `--no-arr` / `--no-str` replace array and string fields by the CLI's placeholders; `--csv`
  prints one comma-separated line per message instead.
- `--field a.b` prints one field: a sub-message as YAML, a primitive as its YAML scalar.
- The message class is imported at run time from the type name the graph advertises
  ('geometry_msgs/msg/Vector3Stamped' → geometry_msgs.msg.Vector3Stamped), so any installed
  type works. The QoS adapts to the publishers as the CLI does (reliable only when all offer it).
- list: names sorted, `-t` adds `[type]`, `-c` prints the count, `-v` prints publisher and
  subscriber counts in the CLI's "Published topics:" / "Subscribed topics:" layout.
"""
from __future__ import annotations

import argparse
import array
import importlib
import os
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import rclpy
import yaml
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosidl_parser import definition as d

DEFAULT_TRUNCATE_LENGTH = 128   # ros2 topic echo's default
TOOL_NODE_NAME = 'starshade_topic_tool'


# ----------------------------------------------------------------------------- formatting (no DDS)

class _Dumper(yaml.Dumper):
    """PyYAML's default dumper (what ros2 uses) plus OrderedDict as a plain mapping, kept
    local so the global yaml module is not changed for other users."""


_Dumper.add_representer(OrderedDict, lambda d, data: d.represent_mapping('tag:yaml.org,2002:map', data.items()))


def is_message(obj) -> bool:
    """Whether `obj` is a ROS message instance (has its field introspection)."""
    return hasattr(obj, 'get_fields_and_field_types')


@dataclass(frozen=True)
class Format:
    """The CLI's output options: truncate_length (None = --full-length), --no-arr, --no-str."""
    truncate: int | None = DEFAULT_TRUNCATE_LENGTH
    no_arr: bool = False
    no_str: bool = False


DEFAULT_FORMAT = Format()


def _type_name(t) -> str:
    if isinstance(t, d.BasicType):
        return t.typename
    if isinstance(t, d.AbstractString):
        return 'string'
    if isinstance(t, d.AbstractWString):
        return 'wstring'
    if isinstance(t, d.NamedType):
        return t.name
    if isinstance(t, d.NamespacedType):
        return '/'.join(t.namespaced_name())
    return 'unknown'


def _array_info(value, field_type) -> str:
    """--no-arr placeholder, worded as the CLI's."""
    name = _type_name(field_type.value_type)
    if isinstance(field_type, d.Array):
        return f'<array type: {name}[{field_type.size}]>'
    if isinstance(field_type, d.BoundedSequence):
        return f'<sequence type: {name}[{field_type.maximum_size}], length: {len(value)}>'
    if isinstance(field_type, d.UnboundedSequence):
        return f'<sequence type: {name}, length: {len(value)}>'
    return 'unknown'


def _convert(value, fmt: Format, field_type=None):
    """A field value → plain Python data, as rosidl_runtime_py's `_convert_value` does it."""
    truncate = fmt.truncate
    if isinstance(value, bytes):
        if truncate is not None and len(value) > truncate:
            return ''.join(chr(c) for c in value[:truncate]) + '...'
        return ''.join(chr(c) for c in value)
    if isinstance(value, str):
        if fmt.no_str:
            return f'<string length: <{len(value)}>>'
        return value[:truncate] + '...' if truncate is not None and len(value) > truncate else value
    if isinstance(value, (array.array, list, tuple, np.ndarray)):
        if fmt.no_arr and field_type is not None:
            return _array_info(value, field_type)
        # numpy arrays (fixed-size fields) and array.array (sequences) become lists of Python
        # scalars: numpy scalars would be dumped as python/object tags.
        items = value.tolist() if isinstance(value, (np.ndarray, array.array)) else list(value)
        cut = truncate is not None and len(items) > truncate
        out = [_convert(v, fmt) for v in (items[:truncate] if cut else items)]
        return [*out, '...'] if cut else out
    if is_message(value):
        return message_to_ordereddict(value, fmt)
    if isinstance(value, np.generic):
        return value.item()
    return value


def message_to_ordereddict(msg, fmt: Format = DEFAULT_FORMAT) -> OrderedDict:
    """Fields of an rclpy message in declaration order, recursively converted."""
    return OrderedDict((name, _convert(getattr(msg, name), fmt, field_type))
                       for name, field_type in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES))


def to_yaml(value, fmt: Format = DEFAULT_FORMAT) -> str:
    """A message (or a field value) as the YAML text `ros2 topic echo` prints before `---`."""
    data = _convert(value, fmt)
    if isinstance(data, (dict, list)):
        return yaml.dump(data, Dumper=_Dumper, allow_unicode=True, width=sys.maxsize, default_flow_style=False)
    # A scalar: the YAML representation without the explicit document end marker ("...").
    text = yaml.dump(data, Dumper=_Dumper, allow_unicode=True, width=sys.maxsize)
    return text[:-4] if text.endswith('\n...\n') else text


def to_csv(value, fmt: Format = DEFAULT_FORMAT, field_type=None) -> str:
    """A message (or a field value) as one line of comma-separated values, as `ros2 topic echo
    --csv` prints it (rosidl_runtime_py's `message_to_csv`): fields flattened in order, Python
    `str()` of each scalar, sequences cut at the truncate length with a final '...'."""
    if isinstance(value, (list, tuple, array.array, np.ndarray)):
        if fmt.no_arr and field_type is not None:
            return _array_info(value, field_type)
        out = ''
        for i, v in enumerate(value):
            out += ',' if out else ''
            if fmt.truncate is not None and i >= fmt.truncate:
                return out + '...'
            out += to_csv(v, fmt)
        return out
    if isinstance(value, (bool, bytes, float, int, str, np.number)):
        if fmt.no_str and isinstance(value, str):
            value = f'<string length: <{len(value)}>>'
        elif isinstance(value, (bytes, str)) and fmt.truncate is not None and len(value) > fmt.truncate:
            value = value[:fmt.truncate] + b'...' if isinstance(value, bytes) else value[:fmt.truncate] + '...'
        return str(value)
    # The CLI joins with "add a comma only if something came before": an empty first field
    # (e.g. an empty sequence) leaves no empty column. Kept, so that columns line up the same.
    out = ''
    for name, ft in zip(value.get_fields_and_field_types(), value.SLOT_TYPES):
        out += (',' if out else '') + to_csv(getattr(value, name), fmt, ft)
    return out


def get_field(msg, path: str | None):
    """`a.b.c` of a message; raises ValueError naming the field that does not exist."""
    if not path:
        return msg
    value = msg
    for part in path.split('.'):
        if not is_message(value) or part not in value.get_fields_and_field_types():
            raise ValueError(f"invalid field '{path}': no '{part}' in {type(value).__name__}")
        value = getattr(value, part)
    return value


def import_message(type_name: str):
    """'pkg/msg/Type' (or 'pkg/Type') → the rclpy message class."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"'{type_name}' is not a message type name (pkg/msg/Type)")
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f"message type '{type_name}' is not installed") from None


# ----------------------------------------------------------------------------- DDS side

def set_domain(domain_id: int | None) -> None:
    """Select the DDS domain; must run before rclpy.init (the context reads it there)."""
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)


def _make_node(rclpy):
    # No rosout and no parameter services: the tool should leave as few traces in the graph as
    # the CLI's own node does.
    return rclpy.create_node(TOOL_NODE_NAME, enable_rosout=False, start_parameter_services=False)


def _adapted_qos(node, topic: str):
    """Reliable / transient-local only when every publisher offers it (the CLI's rule), so that
    the subscription is compatible with whatever publishes and lossless when it can be."""
    infos = node.get_publishers_info_by_topic(topic)
    qos = QoSProfile(depth=100)
    if infos and any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return qos


def wait_for_type(node, rclpy, topic: str, timeout_s: float) -> str | None:
    """Spin until the graph advertises `topic`; its type name, or None on timeout. A topic with
    several types is an error, as in the CLI (which one would be meant?)."""
    deadline = time.monotonic() + timeout_s
    while True:
        for name, types in node.get_topic_names_and_types():
            if name == topic and len(types) > 1:
                raise ValueError(f"cannot echo topic '{topic}': it has more than one type "
                                 f"({', '.join(types)}); give the type as the second argument")
            if name == topic and types:
                return types[0]
        if time.monotonic() >= deadline:
            return None
        rclpy.spin_once(node, timeout_sec=0.05)


def echo(topic: str, *, msg_type: str | None = None, field: str | None = None, count: int | None = None,
         fmt: Format = DEFAULT_FORMAT, csv: bool = False, domain_id: int | None = None,
         wait_s: float = 10.0, out=sys.stdout) -> int:
    """Print messages of `topic` until `count` were printed (forever when None). Exit code."""
    set_domain(domain_id)
    rclpy.init()
    try:
        node = _make_node(rclpy)
        if msg_type is None:
            msg_type = wait_for_type(node, rclpy, topic, wait_s)
            if msg_type is None:
                print(f'topic_echo: error: topic [{topic}] does not appear to be published yet '
                      f'(waited {wait_s:g} s on ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}); '
                      f'give its type as the second argument to subscribe anyway', file=sys.stderr)
                return 1
        cls = import_message(msg_type)
        printed = 0

        def on_message(msg):
            nonlocal printed
            value = get_field(msg, field)
            out.write(to_csv(value, fmt) + '\n' if csv else to_yaml(value, fmt) + '---\n')
            out.flush()
            printed += 1

        # Probe the field once on an empty message: a typo fails now, not at the first message.
        get_field(cls(), field)
        node.create_subscription(cls, topic, on_message, _adapted_qos(node, topic))
        while rclpy.ok() and (count is None or printed < count):
            rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    except ValueError as exc:
        print(f'topic_echo: error: {exc}', file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except BrokenPipeError:              # `topic_echo.py ... | head`: the reader left
        # Point stdout at /dev/null so that the interpreter's final flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        rclpy.try_shutdown()


def _hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/'))


def _settle_graph(node, rclpy, max_s: float, quiet_s: float = 0.5) -> None:
    """Spin until other nodes were discovered and the topic set stayed unchanged for `quiet_s`,
    or `max_s` passed. Measured here: a new participant sometimes misses the others' initial
    announcements and only sees them at their next periodic one, up to ~3 s later; the ros2
    CLI hides that with its daemon, we wait for it."""
    start = time.monotonic()
    last, since = None, start
    while (now := time.monotonic()) - start < max_s:
        others = [n for n in node.get_node_names() if n != node.get_name()]
        topics = sorted(node.get_topic_names_and_types())
        if topics != last:
            last, since = topics, now
        elif others and now - since >= quiet_s:
            return
        rclpy.spin_once(node, timeout_sec=0.05)


def topic_list(*, show_types: bool = False, count_only: bool = False, verbose: bool = False,
               include_hidden: bool = False, spin_time_s: float = 4.0, domain_id: int | None = None,
               out=sys.stdout) -> int:
    """Print the graph's topics like `ros2 topic list [-t] [-c] [-v]`."""
    set_domain(domain_id)
    rclpy.init()
    try:
        node = _make_node(rclpy)
        _settle_graph(node, rclpy, spin_time_s)
        me = node.get_name()
        rows = []
        for name, types in sorted(node.get_topic_names_and_types()):
            if _hidden(name) and not include_hidden:
                continue
            pubs = [i for i in node.get_publishers_info_by_topic(name) if i.node_name != me]
            subs = [i for i in node.get_subscriptions_info_by_topic(name) if i.node_name != me]
            if pubs or subs:                    # topics only this tool created are not listed
                rows.append((name, types, len(pubs), len(subs)))
        if count_only:
            print(len(rows), file=out)
        elif verbose:
            def block(title, idx, noun):
                print(f'{title}:', file=out)
                for name, types, *n in rows:
                    if n[idx]:
                        print(f' * {name} [{", ".join(types)}] {n[idx]} {noun}{"s" if n[idx] > 1 else ""}', file=out)
                print(file=out)
            block('Published topics', 0, 'publisher')
            block('Subscribed topics', 1, 'subscriber')
        else:
            for name, types, _, _ in rows:
                print(f'{name} [{", ".join(types)}]' if show_types else name, file=out)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        rclpy.try_shutdown()


# ----------------------------------------------------------------------------- command lines

def _domain_arg(ap):
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID to use (default: the environment\'s, else 0)')


def echo_main(argv: list[str] | None = None) -> int:
    """Command line of scripts/topic_echo.py."""
    ap = argparse.ArgumentParser(prog='topic_echo.py', description='Print messages of a topic as YAML, like `ros2 topic echo`.')
    ap.add_argument('topic')
    ap.add_argument('message_type', nargs='?', default=None,
                    help='type (e.g. geometry_msgs/msg/Vector3Stamped); default: discovered from the graph')
    ap.add_argument('--once', action='store_true', help='print the first message and exit')
    ap.add_argument('--count', type=int, default=None, help='print N messages and exit')
    ap.add_argument('--field', default=None, help='print only this (dotted) field, e.g. pose.pose.position')
    ap.add_argument('--truncate-length', '-l', type=int, default=DEFAULT_TRUNCATE_LENGTH,
                    help=f'cut arrays, bytes and strings to this length (default {DEFAULT_TRUNCATE_LENGTH})')
    ap.add_argument('--full-length', '-f', action='store_true', help='never cut arrays or strings')
    ap.add_argument('--no-arr', action='store_true', help="don't print array fields of messages")
    ap.add_argument('--no-str', action='store_true', help="don't print string fields of messages")
    ap.add_argument('--csv', action='store_true', help='one line of comma-separated values per message')
    ap.add_argument('--wait', type=float, default=10.0, help='seconds to wait for the topic to appear (default 10)')
    _domain_arg(ap)
    a = ap.parse_args(argv)
    count = 1 if a.once else a.count
    return echo(a.topic, msg_type=a.message_type, field=a.field, count=count,
                fmt=Format(None if a.full_length else a.truncate_length, a.no_arr, a.no_str), csv=a.csv,
                domain_id=a.domain_id, wait_s=a.wait)


def list_main(argv: list[str] | None = None) -> int:
    """Command line of scripts/topic_list.py."""
    ap = argparse.ArgumentParser(prog='topic_list.py', description='List the graph\'s topics, like `ros2 topic list`.')
    ap.add_argument('-t', '--show-types', action='store_true', help='add the type of each topic')
    ap.add_argument('-c', '--count-topics', action='store_true', help='only print the number of topics')
    ap.add_argument('-v', '--verbose', action='store_true', help='publisher and subscriber counts per topic')
    ap.add_argument('-a', '--include-hidden-topics', action='store_true', help='include hidden topics (/_...)')
    ap.add_argument('--spin-time', type=float, default=4.0,
                    help='at most this many seconds of discovery before listing; stops earlier once the graph is '
                         'stable (default 4)')
    _domain_arg(ap)
    a = ap.parse_args(argv)
    return topic_list(show_types=a.show_types, count_only=a.count_topics, verbose=a.verbose,
                      include_hidden=a.include_hidden_topics, spin_time_s=a.spin_time, domain_id=a.domain_id)
