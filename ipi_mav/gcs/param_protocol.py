"""The parameter protocol's answers: PARAM_REQUEST_READ, PARAM_SET, PARAM_ERROR.

Sans-IO: :func:`answer` takes one message and the
:class:`~ipi_mav.autopilot.params.ParamStore` and says what to send; the ground-station
core (:mod:`ipi_mav.gcs.core`) routes it and runs the PARAM_REQUEST_LIST transfers
(:mod:`ipi_mav.gcs.param_list`). As ArduPilot's ``libraries/GCS_MAVLink/GCS_Param.cpp``
(master) answers, where the MAVLink parameter microservice leaves room:

* PARAM_REQUEST_READ by name or by index (``param_index`` >= 0, what MAVProxy uses to
  fill gaps): the PARAM_VALUE (C-cast, :meth:`ParamStore.param_value`);
* PARAM_SET: the stored type wins, the sender's ``param_type`` is ignored (ArduPilot does
  the same; MAVProxy sends REAL32 for every set). A known parameter is **always answered
  with PARAM_VALUE**: the new value if accepted, the unchanged value if refused (out of
  range, non-finite, not an integer for an INT type, or an ``IPI_*`` value whose I + PI
  gains :func:`~ipi_mav.autopilot.params.tuning_error` refuses), then a PARAM_ERROR
  (VALUE_OUT_OF_RANGE; PERMISSION_DENIED if the parameter file cannot be written) and a
  STATUSTEXT saying why; nothing refused is persisted;
* an unknown name or index: no PARAM_VALUE but PARAM_ERROR DOES_NOT_EXIST (``param_index``
  -1 for a name, the index asked with an empty name for an index) and a STATUSTEXT
  naming it.

PARAM_ERROR is ArduPilot master's ``GCS_MAVLINK::send_param_error``, sent by
``handle_param_set`` (DOES_NOT_EXIST for an unknown name, VALUE_OUT_OF_RANGE for a NaN or
infinite value, PERMISSION_DENIED with the "Param write denied" text and the read-only
value's PARAM_VALUE) and by ``param_io_timer`` for a read of an unknown name or index
(DOES_NOT_EXIST), addressed to the sender (``msg.sysid``, ``msg.compid``) on its channel.
ArduPilot checks no range on a set (``set_float``), so every other refusal here is this
vehicle's; it answers as ArduPilot's nearest case, the unchanged value and the error. For a
non-finite value ArduPilot sends PARAM_ERROR alone; here the unchanged PARAM_VALUE comes
too, so a client that does not know PARAM_ERROR (ArduSub 4.5's, MAVProxy 1.8) learns the
value did not change instead of retrying until it times out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from ipi_mav.autopilot.params import ParamStore

__all__ = ["ParamReply", "answer"]

_M = mavlink2
_WARNING = _M.MAV_SEVERITY_WARNING
_DOES_NOT_EXIST = _M.MAV_PARAM_ERROR_DOES_NOT_EXIST


@dataclass
class ParamReply:
    """What :func:`answer` produced: ``messages`` (PARAM_VALUE, PARAM_ERROR) in order,
    ``statustexts`` ((MAV_SEVERITY, text) pairs), ``changed`` (names whose value changed),
    ``refused`` (names whose PARAM_SET was refused, unknown ones included: the answer goes
    to the asker only, as ``GCS_MAVLINK::send_parameter_value`` and ``send_param_error``;
    an accepted set's PARAM_VALUE goes to every link, ``GCS::send_parameter_value``)."""

    messages: list[mavlink2.MAVLink_message] = field(default_factory=list)
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)


def answer(store: ParamStore, msg: mavlink2.MAVLink_message) -> ParamReply:
    """Answer one PARAM_REQUEST_LIST (every value at once; the core paces its own),
    PARAM_REQUEST_READ or PARAM_SET. Targeting is the caller's job; other messages give
    an empty reply."""
    reply = ParamReply()
    kind = msg.get_type()
    if kind == "PARAM_REQUEST_LIST":
        reply.messages.extend(store.param_value(n) for n in store.names)
    elif kind == "PARAM_REQUEST_READ":
        _read(store, msg, reply)
    elif kind == "PARAM_SET":
        name = _clean_id(msg.param_id)
        known = name in store
        old = store.get(name) if known else math.nan
        result = store.set(name, float(msg.param_value))
        if known:
            reply.messages.append(store.param_value(name))
        if not result.accepted:
            reply.messages.append(_param_error(msg, name, -1, result.error))
            reply.statustexts.append((_WARNING, result.reason if known
                                      else f"Unknown parameter {name}"))
            reply.refused.append(name)
        elif result.value != old:
            reply.changed.append(name)
    return reply


def _read(store: ParamStore, msg: mavlink2.MAVLink_message, reply: ParamReply) -> None:
    index = int(msg.param_index)
    name = _clean_id(msg.param_id)
    if index >= 0:
        if index < store.count:
            reply.messages.append(store.param_value(store.names[index]))
        else:
            reply.messages.append(_param_error(msg, "", index, _DOES_NOT_EXIST))
            reply.statustexts.append(
                (_WARNING, f"Param index {index} out of range 0..{store.count - 1}"))
    elif name in store:
        reply.messages.append(store.param_value(name))
    else:
        reply.messages.append(_param_error(msg, name, -1, _DOES_NOT_EXIST))
        reply.statustexts.append((_WARNING, f"Unknown parameter {name}"))


def _param_error(msg: mavlink2.MAVLink_message, name: str, index: int,
                 error: int) -> mavlink2.MAVLink_param_error_message:
    """PARAM_ERROR addressed to the sender of ``msg`` (``send_param_error``)."""
    return _M.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                          name.encode("ascii", "replace"), index, error)


def _clean_id(param_id: object) -> str:
    """A PARAM_* ``param_id`` as a plain str (pymavlink gives str, NUL-stripped)."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return str(param_id).split("\x00", 1)[0].strip()
