"""ROS 2 as DDS sees it: names, types, CDR, type hashes, QoS and discovery, through the
Cyclone DDS Python binding (the ``ros`` extra) and no ROS install.

A ROS 2 node is a DDS participant, its publishers and subscriptions DDS writers and readers
(the RMW layers rmw_cyclonedds_cpp and rmw_fastrtps_cpp both follow the same conventions, so
a plain DDS endpoint that follows them is one more node to the graph):

- **Topic names.** ROS 2 topic ``/camera/image_raw`` is DDS topic ``rt/camera/image_raw``
  (:func:`dds_topic`, :func:`ros_topic`). Services use ``rq/<name>Request`` and
  ``rr/<name>Reply``; ``ros_discovery_info`` carries the node graph. Those are not topics
  and :func:`ros_topic` answers ``None`` for them.
- **Type names.** ``sensor_msgs/msg/Image`` is DDS type ``sensor_msgs::msg::dds_::Image_``
  (:func:`dds_type`, :func:`ros_type`); nested types are named the same way.
- **Types.** :func:`idl_class` builds each DDS type at run time from the message definitions
  of a rosbags typestore (ROS 2 Jazzy's by default, :func:`robolethe.io.types.ros2_typestore`,
  plus whatever a user registers from ``.msg`` text), as a ``final`` IDL struct: base types,
  bounded and unbounded strings, fixed arrays, bounded and unbounded sequences, nested
  messages. ROS 2's ``byte`` is an IDL ``octet``, ``char`` an ``uint8``; a message without
  fields gets ``uint8 structure_needs_at_least_one_member``, as rosidl gives it.
- **Payload.** Plain CDR (XCDR1), little-endian, behind the 4-byte encapsulation header
  ``00 01 00 00``: what rosbag2 stores. :func:`to_cdr` gives the bytes rosbags'
  ``Typestore.serialize_cdr`` gives for the same message, so a live message goes through the
  bag converters unchanged. On the wire the RMWs pad a payload to a multiple of 4 with zeros
  (and leave the header's option bits at 0); :func:`write_cdr` does the same, and rosbags
  reads a padded payload (it accepts up to 3 trailing bytes).
- **Type hashes.** Since Iron every endpoint's USER_DATA QoS policy carries
  ``typehash=RIHS01_<64 hex>;`` (REP-2016; rmw_dds_common's
  ``encode_type_hash_for_user_data_qos``, set on writers and readers alike, no terminating
  NUL): the SHA-256 of the type description as rosidl computes it, which rosbags'
  ``Typestore.hash_rihs01`` reproduces (:func:`type_hash`, :func:`user_data`). The RMW reads
  it back into the graph cache (``ros2 topic info -v`` shows it); Humble ignores the user
  data, so the same endpoints serve Humble, Iron, Jazzy and later.
- **QoS.** Matching is request-offered: a best-effort reader matches reliable and
  best-effort writers, a reliable reader only reliable ones; a volatile reader matches
  volatile and transient-local writers, a transient-local reader only transient-local ones
  (and receives their history on joining, as ``/tf_static`` needs); the data representation
  is XCDR1 only (rmw_cyclonedds_cpp's type support allows nothing else). :func:`reader_qos`
  and :func:`writer_qos` build that, with autodispose off and a transient-local writer
  keeping ``depth`` samples for late joiners, as rmw_cyclonedds_cpp does.
- **Discovery.** :func:`discover` reads DDS's builtin DCPSPublication topic: every writer in
  the domain, ROS 2 node or not. ``ROS_DOMAIN_ID`` picks the domain (:func:`participant`);
  Cyclone reads a user's ``CYCLONEDDS_URI`` itself; :func:`loopback_config` is one that keeps
  everything on 127.0.0.1 (the tests use it).

What this does not do (yet): announce a node in ``ros_discovery_info``, so ``ros2 node list``
does not show these endpoints (``ros2 topic list``/``echo``/``info`` see them, the node shown
as unknown); services and actions; the ``wstring``/``float128`` fields no ROS 2 core message
uses.

Nothing here imports the binding at import time: each function imports it on first use and
raises :class:`robolethe.extras.MissingExtraError` when the ``ros`` extra is missing.
"""

from __future__ import annotations

import importlib
import keyword
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from rosbags.interfaces import Nodetype

from robolethe.extras import require
from robolethe.io.types import normalize_type, ros2_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "EMPTY_FIELD",
    "DataWait",
    "TOPIC_PREFIX",
    "discover",
    "dds_topic",
    "dds_type",
    "domain_id",
    "from_cdr",
    "idl_class",
    "loopback_config",
    "open_reader",
    "open_writer",
    "participant",
    "reader_qos",
    "ros_topic",
    "ros_type",
    "take_cdr",
    "to_cdr",
    "to_message",
    "to_sample",
    "type_hash",
    "user_data",
    "write_cdr",
    "writer_qos",
]

#: The DDS topic prefix of ROS 2 topics (services use ``rq/`` and ``rr/``).
TOPIC_PREFIX = "rt"
#: The one member rosidl gives a message without fields.
EMPTY_FIELD = "structure_needs_at_least_one_member"

_WHAT = "robolethe.ros.dds"
_MODULES: dict[str, Any] = {}


def _binding(module: str) -> Any:
    """A module of the Cyclone DDS binding, imported on first use (the ``ros`` extra)."""
    mod = _MODULES.get(module)
    if mod is None:
        require("ros", _WHAT)
        mod = _MODULES[module] = importlib.import_module(module)
    return mod


# ------------------------------------------------------------------------------ names


def dds_topic(ros_topic: str) -> str:
    """The DDS topic of a ROS 2 topic: ``/camera/image_raw`` → ``rt/camera/image_raw``.

    A relative name (``chatter``) is taken as resolved in the root namespace.

    Raises:
        ValueError: not a topic name (empty, a trailing ``/`` or an empty level).
    """
    name = ros_topic if ros_topic.startswith("/") else f"/{ros_topic}"
    if name == "/" or name.endswith("/") or "//" in name:
        raise ValueError(f"not a ROS 2 topic name: {ros_topic!r}")
    return TOPIC_PREFIX + name


def ros_topic(dds_topic: str) -> str | None:
    """The ROS 2 topic of a DDS topic (``rt/a/b`` → ``/a/b``); ``None`` for DDS topics that
    are not ROS 2 topics (``ros_discovery_info``, the ``rq/``/``rr/`` service topics, any
    other DDS application's)."""
    prefix = TOPIC_PREFIX + "/"
    if not dds_topic.startswith(prefix) or len(dds_topic) == len(prefix):
        return None
    return dds_topic[len(TOPIC_PREFIX):]


def dds_type(msgtype: str) -> str:
    """The DDS type name of a ROS message type: ``sensor_msgs/msg/Image`` →
    ``sensor_msgs::msg::dds_::Image_`` (the ROS 1 spelling ``sensor_msgs/Image`` too).

    Raises:
        ValueError: not ``package/kind/Name``.
    """
    parts = normalize_type(msgtype).split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"not a ROS message type: {msgtype!r} (want package/msg/Name)")
    package, kind, name = parts
    return f"{package}::{kind}::dds_::{name}_"


def ros_type(dds_type: str) -> str | None:
    """The ROS message type of a DDS type name (``std_msgs::msg::dds_::String_`` →
    ``std_msgs/msg/String``); ``None`` for a name that does not follow ROS 2's mangling."""
    parts = dds_type.split("::")
    if (len(parts) != 4 or parts[2] != "dds_" or not parts[0] or not parts[1]
            or len(parts[3]) < 2 or not parts[3].endswith("_")):
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


# ------------------------------------------------------------------------------ types

#: rosbags base type → (cyclonedds.idl.types name, numpy dtype on the wire, numpy dtype
#: in a rosbags message). ROS 2's byte is an IDL octet that rosbags holds as int8.
_BASE: dict[str, tuple[str, str, str]] = {
    "bool": ("bool", "bool", "bool"),
    "byte": ("byte", "uint8", "int8"),
    "char": ("uint8", "uint8", "uint8"),
    # the numeric types: one name in all three
    **{n: (n, n, n) for n in ("int8", "uint8", "int16", "uint16", "int32", "uint32",
                              "int64", "uint64", "float32", "float64")},
}

_Convert = Callable[[Any], Any]


@dataclass(frozen=True)
class _Codec:
    """A message type's DDS class and the conversions between its samples and rosbags'
    message objects."""

    msgtype: str
    cls: type[Any]
    to_sample: _Convert
    to_message: _Convert


_LOCK = threading.RLock()
_CODECS: dict[tuple[int, str], _Codec] = {}
#: Keeps each typestore alive while its id() keys :data:`_CODECS`.
_STORES: dict[int, Typestore] = {}
_BY_CLASS: dict[type[Any], _Codec] = {}


def _store(typestore: Typestore | None) -> Typestore:
    return typestore if typestore is not None else ros2_typestore()


def _codec(msgtype: str, typestore: Typestore | None) -> _Codec:
    store = _store(typestore)
    name = normalize_type(msgtype)
    key = (id(store), name)
    with _LOCK:  # re-entrant: nested types are built while their parent is
        codec = _CODECS.get(key)
        if codec is None:
            codec = _build(name, store)
            _STORES[id(store)] = store
            _CODECS[key] = codec
            _BY_CLASS[codec.cls] = codec
    return codec


def _attr(name: str) -> str:
    """A field's Python attribute, as rosbags names it (``from`` → ``from_``)."""
    return f"{name}_" if keyword.iskeyword(name) else name


def _to_octet(value: Any) -> int:
    return int(value) & 0xFF


def _to_signed_byte(value: Any) -> int:
    v = int(value)
    return v - 256 if v > 127 else v


def _octets(value: Any) -> bytes:
    if isinstance(value, bytes | bytearray | memoryview):
        return bytes(value)
    return np.asarray(value).astype(np.uint8).tobytes()


def _base(base: str, bound: int, types: Any) -> tuple[Any, _Convert | None, _Convert | None]:
    if base == "string":
        return (types.bounded_str[bound] if bound else str), None, None
    if base not in _BASE:
        raise ValueError(f"{base} fields have no mapping onto DDS here")
    idl_type = bool if base == "bool" else getattr(types, _BASE[base][0])
    if base == "byte":
        return idl_type, _to_octet, _to_signed_byte
    return idl_type, None, None


def _primitive_array(base: str, fixed: bool) -> tuple[_Convert, _Convert]:
    """Conversions of an array or sequence of a numeric or bool type: rosbags holds numpy
    arrays, the binding lists (``bytes`` for fixed arrays of octets)."""
    _, wire, held = _BASE[base]
    if fixed and wire == "uint8":
        def to_message(value: Any) -> Any:
            return np.frombuffer(bytes(value), dtype=np.uint8).astype(held)
        return _octets, to_message

    def to_sample(value: Any) -> Any:
        return np.asarray(value).astype(wire, copy=False).tolist()

    if base == "byte":
        def to_message(value: Any) -> Any:
            return np.asarray(value, dtype=np.uint8).view(np.int8)
    else:
        def to_message(value: Any) -> Any:
            return np.asarray(value, dtype=held)
    return to_sample, to_message


def _field(desc: Any, store: Typestore, types: Any
           ) -> tuple[Any, _Convert | None, _Convert | None]:
    """A field's IDL type and its conversions (``None``: the value passes as it is)."""
    kind, rest = desc
    if kind == Nodetype.BASE:
        base, bound = rest
        return _base(base, bound, types)
    if kind == Nodetype.NAME:
        sub = _codec(rest, store)
        return sub.cls, sub.to_sample, sub.to_message
    if kind not in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        raise ValueError(f"unknown field kind {kind!r}")
    element, count = rest
    fixed = kind == Nodetype.ARRAY
    elem_type, elem_in, elem_out = _field(element, store, types)
    if fixed:
        idl_type = types.array[elem_type, count]
    else:
        idl_type = types.sequence[elem_type, count] if count else types.sequence[elem_type]
    if element[0] == Nodetype.BASE and element[1][0] != "string":
        to_sample, to_message = _primitive_array(element[1][0], fixed)
        return idl_type, to_sample, to_message
    if elem_in is None or elem_out is None:  # strings
        return idl_type, list, list
    e_in, e_out = elem_in, elem_out

    def nested_in(value: Any) -> Any:
        return [e_in(v) for v in value]

    def nested_out(value: Any) -> Any:
        return [e_out(v) for v in value]

    return idl_type, nested_in, nested_out


def _build(msgtype: str, store: Typestore) -> _Codec:
    idl = _binding("cyclonedds.idl")
    types = _binding("cyclonedds.idl.types")
    if msgtype not in store.fielddefs:
        raise ValueError(f"the typestore has no definition of {msgtype!r}: register its .msg "
                         "text (rosbags.typesys.get_types_from_msg)")
    fields = store.fielddefs[msgtype][1]
    annotations: dict[str, Any] = {}
    ins: list[tuple[str, _Convert | None]] = []
    outs: list[tuple[str, _Convert | None]] = []
    for name, desc in fields:
        idl_type, to_sample, to_message = _field(desc, store, types)
        annotations[_attr(name)] = idl_type
        ins.append((_attr(name), to_sample))
        outs.append((_attr(name), to_message))
    if not fields:  # rosbags adds the member itself; a typestore that did not gets it here
        annotations[EMPTY_FIELD] = types.uint8
    cls = idl.make_idl_struct(msgtype.replace("/", "__"), dds_type(msgtype), annotations)
    message_cls = store.types[msgtype]
    empty = not fields

    def sample_of(message: Any) -> Any:
        if empty:
            return cls(**{EMPTY_FIELD: 0})
        return cls(**{a: getattr(message, a) if f is None else f(getattr(message, a))
                      for a, f in ins})

    def message_of(sample: Any) -> Any:
        return message_cls(**{a: getattr(sample, a) if f is None else f(getattr(sample, a))
                              for a, f in outs})

    return _Codec(msgtype, cls, sample_of, message_of)


def idl_class(msgtype: str, typestore: Typestore | None = None) -> type[Any]:
    """The Cyclone DDS class (an ``IdlStruct``) of a ROS message type, built from the
    typestore's definition (ROS 2 Jazzy's by default) and cached per typestore and type.

    Its DDS type name is :func:`dds_type` of ``msgtype``, its nested types' likewise
    (``builtin_interfaces::msg::dds_::Time_``); fields are named as rosbags names them.

    Raises:
        ValueError: the typestore does not define ``msgtype`` (or a type it uses).
        MissingExtraError: the ``ros`` extra is not installed.
    """
    return _codec(msgtype, typestore).cls


def to_sample(message: Any, msgtype: str | None = None,
              typestore: Typestore | None = None) -> Any:
    """A rosbags message object (``typestore.types[msgtype](...)``) as a sample of
    :func:`idl_class` (``msgtype`` defaults to the message's own ``__msgtype__``)."""
    name = msgtype if msgtype is not None else getattr(message, "__msgtype__", None)
    if not isinstance(name, str):
        raise TypeError(f"{type(message).__name__} is not a rosbags message; name its type")
    return _codec(name, typestore).to_sample(message)


def to_message(sample: Any) -> Any:
    """A sample of an :func:`idl_class` class as the rosbags message object of the
    typestore it was built from (numpy arrays where rosbags has them)."""
    codec = _BY_CLASS.get(type(sample))
    if codec is None:
        raise TypeError(f"{type(sample).__name__} is not a class idl_class built")
    return codec.to_message(sample)


def to_cdr(sample: Any) -> bytes:
    """A sample as CDR (XCDR1, little-endian, with the encapsulation header): the bytes
    rosbags' ``serialize_cdr`` gives for the same message, unpadded."""
    support = _binding("cyclonedds.idl._support")
    return bytes(sample.serialize(endianness=support.Endianness.Little, use_version_2=False))


def from_cdr(msgtype: str, data: bytes | bytearray | memoryview,
             typestore: Typestore | None = None) -> Any:
    """CDR bytes (as rosbag2 stores them, either endianness, trailing padding allowed) as a
    sample of :func:`idl_class`."""
    return _codec(msgtype, typestore).cls.deserialize(bytes(data))


def type_hash(msgtype: str, typestore: Typestore | None = None) -> str:
    """The ROS 2 type hash (REP-2016, ``RIHS01_`` and 64 hex digits) of a message type."""
    store = _store(typestore)
    name = normalize_type(msgtype)
    if name not in store.fielddefs:
        raise ValueError(f"the typestore has no definition of {msgtype!r}")
    return store.hash_rihs01(name)


def user_data(msgtype: str, typestore: Typestore | None = None) -> bytes:
    """The USER_DATA of a ROS 2 (Iron and later) endpoint of ``msgtype``:
    ``b"typehash=RIHS01_…;"``."""
    return f"typehash={type_hash(msgtype, typestore)};".encode("ascii")


# ------------------------------------------------------------------------------ QoS


def _qos(reliable: bool, transient_local: bool, depth: int, msgtype: str | None,
         typestore: Typestore | None, writer: bool) -> Any:
    if depth < 1:
        raise ValueError(f"a keep-last depth is at least 1, not {depth}")
    qos = _binding("cyclonedds.qos")
    util = _binding("cyclonedds.util")
    policy = qos.Policy
    policies: list[Any] = [
        (policy.Reliability.Reliable(max_blocking_time=util.duration(seconds=1)) if reliable
         else policy.Reliability.BestEffort),
        policy.Durability.TransientLocal if transient_local else policy.Durability.Volatile,
        policy.History.KeepLast(depth),
        policy.DataRepresentation(use_cdrv0_representation=True),
    ]
    if writer:
        policies.append(policy.WriterDataLifecycle(autodispose=False))
        if transient_local:
            policies.append(policy.DurabilityService(
                cleanup_delay=0, history=policy.History.KeepLast(depth),
                max_samples=-1, max_instances=-1, max_samples_per_instance=-1))
    if msgtype is not None:
        policies.append(policy.Userdata(data=user_data(msgtype, typestore)))
    return qos.Qos(*policies)


def reader_qos(reliable: bool = False, depth: int = 100, *, msgtype: str | None = None,
               transient_local: bool = False, typestore: Typestore | None = None) -> Any:
    """A reader's QoS: best-effort by default (it then matches every writer, reliable or
    not), volatile (matches volatile and transient-local writers), keep-last ``depth``,
    XCDR1; with ``msgtype``, the type hash in the user data (:func:`user_data`).

    ``reliable=True`` matches only reliable writers and has them resend what was lost;
    ``transient_local=True`` (for ``/tf_static``-like latched topics) matches only
    transient-local writers and receives their history on joining.
    """
    return _qos(reliable, transient_local, depth, msgtype, typestore, writer=False)


def writer_qos(reliable: bool = True, transient_local: bool = False, depth: int = 10, *,
               msgtype: str | None = None, typestore: Typestore | None = None) -> Any:
    """A writer's QoS, ROS 2's default publisher profile by default: reliable (a write
    blocks at most 1 s on a full history), volatile, keep-last 10, XCDR1, autodispose off;
    ``transient_local=True`` keeps the last ``depth`` samples for late-joining readers
    (``/tf_static``); with ``msgtype``, the type hash in the user data."""
    return _qos(reliable, transient_local, depth, msgtype, typestore, writer=True)


# ------------------------------------------------------------------------------ participants


#: The socket buffers :func:`loopback_config` asks for (Cyclone DDS's own default is far
#: smaller; large samples need room for a burst of fragments).
SOCKET_BUFFER = "4MB"


def loopback_config(domain_id: int | None = None, *, max_participants: int = 32) -> str:
    """A ``CYCLONEDDS_URI`` (the XML itself) that keeps DDS on this machine.

    Traffic uses only the 127.0.0.1 interface (``lo``), multicast is off, and participants
    find one another by unicast discovery: each takes the first free participant index
    (``ParticipantIndex`` auto, its own unicast ports) and sends its announcements to the
    ports of indices ``0 … max_participants - 1`` on 127.0.0.1. ``max_participants`` counts
    processes on one domain (a process's participants share its index). ``domain_id``
    limits the configuration to that domain; by default it applies to any.

    Camera frames are large samples: the socket buffers ask for :data:`SOCKET_BUFFER` (the
    kernel caps them at ``net.core.rmem_max``/``wmem_max``) and messages are up to 64 kB,
    so a frame travels in few fragments and a burst of them fits the receive buffer (with
    the defaults, a reliable 1280×720 stream at 30 Hz lost half its frames in the writer's
    keep-last history while fragments were resent; docs/decisions/018).

    Every process of the graph needs it: ``CYCLONEDDS_URI="$(python -c 'from
    robolethe.ros.dds import loopback_config; print(loopback_config())')"``, or set it in
    the environment before the first participant is created.
    """
    if max_participants < 1:
        raise ValueError("max_participants is at least 1")
    domain = "any" if domain_id is None else str(int(domain_id))
    return (
        "<CycloneDDS>"
        f'<Domain Id="{domain}">'
        "<General>"
        '<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
        "<AllowMulticast>false</AllowMulticast>"
        "<MaxMessageSize>65500B</MaxMessageSize>"
        "</General>"
        "<Discovery>"
        "<ParticipantIndex>auto</ParticipantIndex>"
        f"<MaxAutoParticipantIndex>{max_participants - 1}</MaxAutoParticipantIndex>"
        '<Peers><Peer address="127.0.0.1"/></Peers>'
        "</Discovery>"
        "<Internal>"
        f'<SocketReceiveBufferSize max="{SOCKET_BUFFER}"/>'
        f'<SocketSendBufferSize max="{SOCKET_BUFFER}"/>'
        "</Internal>"
        "</Domain>"
        "</CycloneDDS>"
    )


def domain_id() -> int:
    """The domain of ``ROS_DOMAIN_ID``, 0 where it is unset or empty (as ROS 2 does).

    Raises:
        ValueError: ``ROS_DOMAIN_ID`` is not a number.
    """
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is not a domain number") from None


def participant(domain: int | None = None) -> Any:
    """A DDS participant on ``domain``, else on ``ROS_DOMAIN_ID``, else on 0. Cyclone reads
    ``CYCLONEDDS_URI`` (a file or the XML itself) when the process's first participant on a
    domain is created."""
    dom = domain if domain is not None else domain_id()
    return _binding("cyclonedds.domain").DomainParticipant(dom)


def open_reader(participant: Any, topic: str, msgtype: str, *, reliable: bool = False,
                depth: int = 100, transient_local: bool = False,
                typestore: Typestore | None = None) -> Any:
    """A DataReader of ROS 2 topic ``topic`` (``/camera/image_raw``) of type ``msgtype``,
    with :func:`reader_qos` and the type hash; its samples are :func:`idl_class`'s."""
    cls = idl_class(msgtype, typestore)
    dds_t = _binding("cyclonedds.topic").Topic(participant, dds_topic(topic), cls)
    qos = reader_qos(reliable, depth, msgtype=msgtype, transient_local=transient_local,
                     typestore=typestore)
    return _binding("cyclonedds.sub").DataReader(participant, dds_t, qos=qos)


def open_writer(participant: Any, topic: str, msgtype: str, *, reliable: bool = True,
                transient_local: bool = False, depth: int = 10,
                typestore: Typestore | None = None) -> Any:
    """A DataWriter of ROS 2 topic ``topic`` of type ``msgtype``, with :func:`writer_qos`
    and the type hash."""
    cls = idl_class(msgtype, typestore)
    dds_t = _binding("cyclonedds.topic").Topic(participant, dds_topic(topic), cls)
    qos = writer_qos(reliable, transient_local, depth, msgtype=msgtype, typestore=typestore)
    return _binding("cyclonedds.pub").DataWriter(participant, dds_t, qos=qos)


def _any_state(core: Any) -> int:
    """The mask of every sample, view and instance state: a take or a wait covers them all."""
    return int(core.SampleState.Any | core.ViewState.Any | core.InstanceState.Any)


def take_cdr(reader: Any, max_samples: int = 256) -> list[tuple[bytes, int]]:
    """Take up to ``max_samples`` samples from a reader as they came, CDR bytes (header
    included, the writer's padding too) and source timestamps (ns since the epoch), without
    building Python samples: ``typestore.deserialize_cdr`` reads them directly."""
    clayer = _binding("cyclonedds._clayer")
    core = _binding("cyclonedds.core")
    ret = clayer.ddspy_take(reader._ref, _any_state(core), max_samples)
    if isinstance(ret, int):
        raise core.DDSException(ret, "while taking samples")
    return [(bytes(data), int(info.source_timestamp)) for data, info in ret if info.valid_data]


class DataWait:
    """Waits until one of some readers holds a sample, without polling: a DDS WaitSet with a
    ReadCondition (any sample state) on each reader. The wait blocks in Cyclone's C code,
    with the GIL released.

    Args:
        participant: the participant the readers belong to.
    """

    def __init__(self, participant: Any) -> None:
        core = _binding("cyclonedds.core")
        self._core = core
        self._waitset = core.WaitSet(participant)
        self._mask = _any_state(core)
        self._conditions: list[Any] = []  # the conditions live as long as the wait

    def add(self, reader: Any) -> None:
        """Wake up for this reader's samples too."""
        condition = self._core.ReadCondition(reader, self._mask)
        self._waitset.attach(condition)
        self._conditions.append(condition)

    def wait(self, timeout_s: float) -> bool:
        """Block until a reader holds a sample (``True``) or ``timeout_s`` passes."""
        if not self._conditions:
            time.sleep(max(0.0, timeout_s))
            return False
        return int(self._waitset.wait(max(0, int(timeout_s * 1e9)))) > 0


def write_cdr(writer: Any, data: bytes | bytearray | memoryview,
              timestamp: int | None = None) -> None:
    """Publish CDR bytes as they are (``typestore.serialize_cdr``'s, or a bag's), padded to a
    multiple of 4 as the RMWs pad; ``timestamp`` is the source timestamp in ns.

    Raises:
        ValueError: not plain CDR (the header is not ``00 00`` or ``00 01``).
    """
    raw = bytes(data)
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise ValueError("not plain CDR: the encapsulation header is not 00 00 or 00 01")
    raw += b"\0" * (-len(raw) % 4)
    clayer = _binding("cyclonedds._clayer")
    ret = (clayer.ddspy_write(writer._ref, raw) if timestamp is None
           else clayer.ddspy_write_ts(writer._ref, raw, timestamp))
    if ret < 0:
        raise _binding("cyclonedds.core").DDSException(ret, "while writing a sample")


def discover(participant: Any, timeout_s: float) -> list[tuple[str, str]]:
    """The (ROS 2 topic, ROS message type) pairs that writers in the domain offer, sorted,
    each once, as seen within ``timeout_s`` seconds (discovery is gradual: this waits the
    whole time). DDS writers that are not ROS 2 topics are left out."""
    builtin = _binding("cyclonedds.builtin")
    reader = builtin.BuiltinDataReader(participant, builtin.BuiltinTopicDcpsPublication)
    found: set[tuple[str, str]] = set()
    deadline = time.monotonic() + max(0.0, timeout_s)
    while True:
        while batch := reader.take(N=256):
            for endpoint in batch:
                name = getattr(endpoint, "topic_name", None)
                dtype = getattr(endpoint, "type_name", None)
                if isinstance(name, str) and isinstance(dtype, str):
                    topic, msgtype = ros_topic(name), ros_type(dtype)
                    if topic is not None and msgtype is not None:
                        found.add((topic, msgtype))
        left = deadline - time.monotonic()
        if left <= 0:
            return sorted(found)
        time.sleep(min(0.05, left))
