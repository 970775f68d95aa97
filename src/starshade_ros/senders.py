"""Subscriptions that know who sent each message (the check that uses it:
`starshade_msgs_py.publishers`).

rclpy Jazzy drops the publisher's GID: its `take_message` (called by both the Python executors and
the C++ `EventsExecutor`) returns a message-info dict of timestamps and sequence numbers only,
although rcl fills `rmw_message_info_t.publisher_gid`. `SenderSubscription` therefore takes its
messages itself, through rcl's C API (`rcl_take` as rclpy does, `rcl_take_serialized_message` for
a raw subscription), as an rclpy `Waitable`: every rclpy executor drives a Waitable, the
EventsExecutor through the subscription's new-message callback as for a plain subscription.
"""
from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.type_support import check_is_valid_msg_type
from rclpy.waitable import NumberOfEntities, Waitable

# rmw's GID storage (RMW_GID_STORAGE_SIZE of Jazzy's rmw) and rcl's "nothing to take" code.
GID_SIZE = 16
_RCL_RET_OK = 0
_RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p), ('state', ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):      # rcutils_uint8_array_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):                    # rmw_gid_t
    _fields_ = [('implementation_identifier', ctypes.c_char_p), ('data', ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):            # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64), ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


_LIBS: dict[str, Any] = {}


def _rcl() -> tuple[Any, Any]:
    """The rcl and rcutils libraries (the copies rclpy already loaded: same soname), with the
    signatures used here."""
    if not _LIBS:
        rcl, rcutils = ctypes.CDLL('librcl.so'), ctypes.CDLL('librcutils.so')
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_SerializedMessage), ctypes.c_size_t,
                                                     ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_SerializedMessage)]
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage),
                                                    ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        rcl.rcl_take.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        _LIBS.update(rcl=rcl, rcutils=rcutils)
    return _LIBS['rcl'], _LIBS['rcutils']


_capsule_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_capsule_pointer.restype = ctypes.c_void_p
_capsule_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]


class _MessageFunctions:
    """A message type's own C functions (its rosidl-generated Python extension's, the ones rclpy's
    take uses): create a C message, convert it to the Python message, destroy it."""

    def __init__(self, msg_type: Any):
        def function(capsule: Any, prototype: Any) -> Any:
            return prototype(_capsule_pointer(capsule, None))
        self.create = function(msg_type._CREATE_ROS_MESSAGE, ctypes.CFUNCTYPE(ctypes.c_void_p))
        # PYFUNCTYPE: called with the GIL held, as it builds Python objects (a new reference)
        self.to_python = function(msg_type._CONVERT_TO_PY, ctypes.PYFUNCTYPE(ctypes.py_object, ctypes.c_void_p))
        self.destroy = function(msg_type._DESTROY_ROS_MESSAGE, ctypes.CFUNCTYPE(None, ctypes.c_void_p))


class SenderSubscription(Waitable):
    """A subscription whose callback gets `(message, publisher_gid)`.

    Parameters
    ----------
    node : rclpy.node.Node
        The node it belongs to (its default callback group; added to its waitables).
    msg_type : type
        The rclpy message class.
    topic : str
        The topic name.
    qos : rclpy.qos.QoSProfile
        Its QoS.
    callback : callable
        Called with the message (the serialized bytes if `raw`) and the publisher's GID (bytes),
        in the order the messages were received.
    raw : bool
        Hand on the serialized bytes instead of the deserialized message.
    """

    def __init__(self, node: Any, msg_type: Any, topic: str, qos: Any,
                 callback: Callable[[Any, bytes], None], raw: bool = False):
        super().__init__(node.default_callback_group)  # type: ignore[no-untyped-call]  # rclpy: no annotations
        check_is_valid_msg_type(msg_type)     # also loads its type support, as create_subscription does
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.topic = topic
        self._msg_type = msg_type
        self._raw = raw
        self._callback = callback
        self._rcl, rcutils = _rcl()
        self._allocator = rcutils.rcutils_get_default_allocator()
        self._buffer = _SerializedMessage()
        if rcutils.rcutils_uint8_array_init(ctypes.byref(self._buffer), 0, ctypes.byref(self._allocator)):
            raise RuntimeError(f'cannot allocate a message buffer for {topic}')
        self._info = _MessageInfo()
        self._functions = None if raw else _MessageFunctions(msg_type)
        self._index = -1
        self._node = node
        node.add_waitable(self)

    # ------------------------------------------------------------------ rclpy Waitable protocol
    def __enter__(self) -> None:
        self.handle.__enter__()

    def __exit__(self, *exc: Any) -> None:
        self.handle.__exit__(*exc)

    def get_num_entities(self) -> NumberOfEntities:
        """One subscription."""
        return NumberOfEntities(num_subs=1)

    def add_to_wait_set(self, wait_set: Any) -> None:
        """Put the subscription in `wait_set`."""
        self._index = wait_set.add_subscription(self.handle)

    def is_ready(self, wait_set: Any) -> bool:
        """Whether the subscription has a message in `wait_set`."""
        return bool(wait_set.is_ready('subscription', self._index))

    def take_data(self) -> None:
        """Take one message and hand it to the callback (nothing left for `execute`). One per
        call, as rclpy takes one per ready event: the node then handles its inputs in the order
        they arrived across topics (the recorder pairs /truth/relative with /truth/relative_accel
        that way), where draining one topic's queue would put a later message ahead of another
        topic's earlier one. Taken as rclpy takes it (into a C message of the type, converted by
        the type's own function), or serialized for a raw subscription."""
        functions = self._functions
        with self.handle:
            if functions is None:
                ret = self._rcl.rcl_take_serialized_message(self.handle.pointer, ctypes.byref(self._buffer),
                                                            ctypes.byref(self._info), None)
                taken = ctypes.string_at(self._buffer.buffer, self._buffer.buffer_length) if ret == _RCL_RET_OK \
                    else None
            else:
                c_message = functions.create()
                if not c_message:
                    raise MemoryError(f'cannot create a message of {self.topic}')
                try:
                    ret = self._rcl.rcl_take(self.handle.pointer, c_message, ctypes.byref(self._info), None)
                    taken = functions.to_python(c_message) if ret == _RCL_RET_OK else None
                finally:
                    functions.destroy(c_message)
        if ret == _RCL_RET_SUBSCRIPTION_TAKE_FAILED:
            return None
        if ret != _RCL_RET_OK:
            raise RuntimeError(f'rcl_take on {self.topic} failed (rcl code {ret})')
        self._callback(taken, bytes(self._info.publisher_gid.data))
        return None

    async def execute(self, taken_data: None) -> None:
        """Nothing: `take_data` delivered the message."""
        return None

    # ------------------------------------------------------------------ like rclpy's Subscription
    @property
    def topic_name(self) -> str:
        """The topic name."""
        return self.topic

    def get_publisher_count(self) -> int:
        """The number of publishers matched."""
        with self.handle:
            return int(self.handle.get_publisher_count())

    def destroy(self) -> None:
        """Remove it from its node and free the rcl subscription and the buffer."""
        if self._index == -2:
            return
        self._index = -2
        self._node.remove_waitable(self)
        self.handle.destroy_when_not_in_use()
        _rcl()[1].rcutils_uint8_array_fini(ctypes.byref(self._buffer))
