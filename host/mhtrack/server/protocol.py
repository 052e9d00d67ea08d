"""The target server's protocol: newline-delimited JSON, one request or answer per line.

A request is an object ``{"id": ID, "cmd": NAME_OR_NUMBER, "token": "...", ARG: VALUE, ...}``:
``id`` (optional, a number, string or null) is echoed in the answer; ``cmd`` is a command name or
its numeric id in the function mapper (the thesis's §3.7: the client sends a command id and the
function mapper calls the function that packs the data); ``token`` is needed by control commands
(the server always has one); the command's arguments sit beside them. Every integer in a request is
64-bit (:data:`INT_MIN` .. :data:`INT_MAX`), as most JSON libraries read them. Answers are
``{"id": ID, "ok": true, "result": ...}`` or
``{"id": ID, "ok": false, "error": {"code": CODE, "message": TEXT}}``. Subscriptions push
``{"type": "targets", ...}`` and ``{"type": "event", ...}`` lines, which carry no ``id``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from mhtrack.snapshot import TARGET_FIELDS

# error codes
BAD_JSON = "bad_json"                # the line is not UTF-8 JSON
BAD_REQUEST = "bad_request"          # not an object, or cmd / id / token of the wrong type
UNKNOWN_COMMAND = "unknown_command"
BAD_ARGUMENT = "bad_argument"        # unknown argument, wrong type, missing or out of range
LINE_TOO_LONG = "line_too_long"
UNAUTHORIZED = "unauthorized"        # a control command without the right token
NOT_FOUND = "not_found"              # no such target, zone or subscription
INVALID_VALUE = "invalid_value"      # a parameter or zone the configuration rules refuse
TOO_MANY_CLIENTS = "too_many_clients"  # all places (or this address's) taken; the connection is closed
TOO_MANY_SUBSCRIPTIONS = "too_many_subscriptions"  # the client holds [server] max_subscriptions already
IDLE_TIMEOUT = "idle_timeout"        # no valid request within [server] idle_timeout_s; then closed
INTERNAL = "internal"                # a bug on the server's side; the connection stays usable
ERROR_CODES = (BAD_JSON, BAD_REQUEST, UNKNOWN_COMMAND, BAD_ARGUMENT, LINE_TOO_LONG, UNAUTHORIZED, NOT_FOUND,
               INVALID_VALUE, TOO_MANY_CLIENTS, TOO_MANY_SUBSCRIPTIONS, IDLE_TIMEOUT, INTERNAL)


class ProtocolError(Exception):
    """An error answer: ``code`` from :data:`ERROR_CODES` and a message for people."""

    def __init__(self, code: str, message: str, request_id=None):
        super().__init__(message)
        self.code = code
        self.message = message
        self.request_id = request_id


INT_MIN, INT_MAX = -2**63, 2**63 - 1  # the range of a request's integers
_INT_DIGITS = len(str(INT_MIN))       # the longest literal of that range, sign included
_OUT_OF_RANGE = object()              # what an integer literal outside it reads as


@dataclass(frozen=True)
class Arg:
    kind: str              # int, number, bool, str, int_list, fields, any, object
    required: bool = False
    minimum: float | None = None
    doc: str = ""


@dataclass(frozen=True)
class Command:
    name: str
    id: int
    control: bool
    args: dict
    doc: str


def _commands() -> dict[str, Command]:
    ids = Arg("int_list", doc="target ids; absent = all")
    fields = Arg("fields", doc=f"target fields out of {', '.join(TARGET_FIELDS)}; absent = all")
    zone = Arg("str", doc="only targets inside the zone (or, for a robot zone, within its safety distance)")
    table = [
        ("ping", 1, False, {}, "liveness check; answers the server's time"),
        ("get_state", 2, False, {}, "running / standby / stopped, frame, fps, lighting, background update"),
        ("get_targets", 3, False, {"ids": ids, "fields": fields, "zone": zone}, "the targets of the last frame"),
        ("get_target", 4, False, {"target": Arg("int", True, doc="target id"), "fields": fields}, "one target"),
        ("subscribe", 5, False, {"every_ms": Arg("number", minimum=0.0, doc="at most one update per this many "
                                                 "ms; absent or 0 = every frame"),
                                 "ids": ids, "fields": fields, "zone": zone,
                                 "events": Arg("bool", doc="also push events (default true)")},
         "push target updates (and events); answers the subscription number"),
        ("unsubscribe", 6, False, {"sub": Arg("int", doc="subscription number; absent = all")}, "stop updates"),
        ("start", 7, True, {}, "process frames (after stop: from the start of the source)"),
        ("stop", 8, True, {}, "stop processing; the target list is emptied"),
        ("standby", 9, True, {}, "pause processing; the last targets stay"),
        ("get_params", 10, False, {}, "the parameters that may change online"),
        ("set_param", 11, True, {"key": Arg("str", True, doc="section.key"), "value": Arg("any", True)},
         "change one online parameter"),
        ("get_zones", 12, False, {}, "the zones and who intrudes"),
        ("set_zone", 13, True, {"zone": Arg("object", True, doc="{name, polygon: [[x, y], ...], "
                                            "safety_distance}")}, "add or replace a zone"),
        ("remove_zone", 14, True, {"name": Arg("str", True)}, "remove a zone"),
        ("get_events", 15, False, {"since": Arg("int", doc="only events of frames after this one")},
         "recent events (the last 1000)"),
        ("commands", 16, False, {}, "this table: names, ids, arguments"),
    ]
    return {name: Command(name, cid, control, args, doc) for name, cid, control, args, doc in table}


COMMANDS = _commands()
COMMANDS_BY_ID = {c.id: c for c in COMMANDS.values()}
RESERVED = ("id", "cmd", "token")


@dataclass(frozen=True)
class Request:
    id: object
    command: Command
    args: dict
    token: str | None


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return (_is_int(v) or isinstance(v, float)) and math.isfinite(v)


def _check_arg(cmd: Command, name: str, spec: Arg, value, rid):
    def bad(expected):
        raise ProtocolError(BAD_ARGUMENT, f"{cmd.name}: '{name}' must be {expected}, got {json.dumps(value)}", rid)

    kind = spec.kind
    if kind == "int" and not _is_int(value):
        bad("an integer")
    if kind == "number" and not _is_number(value):
        bad("a number")
    if kind == "bool" and not isinstance(value, bool):
        bad("true or false")
    if kind == "str" and not isinstance(value, str):
        bad("a string")
    if kind == "object" and not isinstance(value, dict):
        bad("an object")
    if kind == "int_list" and not (isinstance(value, list) and all(_is_int(v) for v in value)):
        bad("a list of integers")
    if kind == "fields":
        if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
            bad("a non-empty list of field names")
        unknown = [v for v in value if v not in TARGET_FIELDS]
        if unknown:
            raise ProtocolError(BAD_ARGUMENT, f"{cmd.name}: unknown field(s) {', '.join(unknown)}; "
                                f"fields: {', '.join(TARGET_FIELDS)}", rid)
    if spec.minimum is not None and value < spec.minimum:
        bad(f">= {spec.minimum}")
    return value


def _loads(text: str):
    """The JSON value of ``text``, and whether an integer in it lies outside [INT_MIN, INT_MAX].

    Such an integer reads as ``_OUT_OF_RANGE`` without being converted: ``int()`` of a literal
    costs time quadratic in its length and raises past 4300 digits, and beyond a float's range
    ``math.isfinite`` raises on it.
    """
    out_of_range = False

    def parse_int(literal: str):
        nonlocal out_of_range
        value = int(literal) if len(literal) <= _INT_DIGITS else None
        if value is None or not INT_MIN <= value <= INT_MAX:
            out_of_range = True
            return _OUT_OF_RANGE
        return value

    return json.loads(text, parse_int=parse_int), out_of_range


def _holds(value, item) -> bool:
    """Whether ``item`` is ``value`` or sits anywhere inside its lists and objects (iteratively:
    a nesting that json.loads accepts must not exhaust the stack here)."""
    stack = [value]
    while stack:
        v = stack.pop()
        if v is item:
            return True
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, dict):
            stack.extend(v.values())
    return False


def parse_request(line: bytes) -> Request:
    """Parse and check one request line; raises :class:`ProtocolError` with the request's id when
    it could be read."""
    try:
        data, out_of_range = _loads(line.decode("utf-8"))
    except UnicodeDecodeError:
        raise ProtocolError(BAD_JSON, "the line is not UTF-8") from None
    except json.JSONDecodeError as exc:
        raise ProtocolError(BAD_JSON, f"not JSON: {exc.msg} at column {exc.colno}") from None
    except RecursionError:
        raise ProtocolError(BAD_JSON, "JSON nested too deeply") from None
    if not isinstance(data, dict):
        kind = "int" if data is _OUT_OF_RANGE else type(data).__name__
        raise ProtocolError(BAD_REQUEST, f"a request must be a JSON object, got {kind}")
    rid = data.get("id")
    if not (rid is None or isinstance(rid, str) or _is_number(rid)):
        raise ProtocolError(BAD_REQUEST, "'id' must be a number (a 64-bit integer), a string or null")
    if out_of_range:
        name = next(k for k, v in data.items() if _holds(v, _OUT_OF_RANGE))
        raise ProtocolError(BAD_ARGUMENT, f"'{name}': integers must lie in [-2**63, 2**63 - 1] "
                            "(a larger number needs a decimal point or an exponent)", rid)
    cmd_key = data.get("cmd")
    if isinstance(cmd_key, str):
        cmd = COMMANDS.get(cmd_key)
    elif _is_int(cmd_key):
        cmd = COMMANDS_BY_ID.get(cmd_key)
    elif cmd_key is None:
        raise ProtocolError(BAD_REQUEST, "missing 'cmd' (a command name or number)", rid)
    else:
        raise ProtocolError(BAD_REQUEST, f"'cmd' must be a command name or number, got {json.dumps(cmd_key)}", rid)
    if cmd is None:
        raise ProtocolError(UNKNOWN_COMMAND, f"unknown command {json.dumps(cmd_key)}; commands: "
                            + ", ".join(f"{c.name} ({c.id})" for c in COMMANDS.values()), rid)
    token = data.get("token")
    if token is not None and not isinstance(token, str):
        raise ProtocolError(BAD_REQUEST, "'token' must be a string", rid)
    args = {}
    for name, value in data.items():
        if name in RESERVED:
            continue
        spec = cmd.args.get(name)
        if spec is None:
            allowed = ", ".join(cmd.args) or "none"
            raise ProtocolError(BAD_ARGUMENT, f"{cmd.name}: unknown argument '{name}'; arguments: {allowed}", rid)
        args[name] = _check_arg(cmd, name, spec, value, rid)
    for name, spec in cmd.args.items():
        if spec.required and name not in args:
            raise ProtocolError(BAD_ARGUMENT, f"{cmd.name}: missing argument '{name}'", rid)
    return Request(rid, cmd, args, token)


def encode(message: dict) -> bytes:
    """One protocol line (compact JSON + newline)."""
    return (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()


def answer(request_id, result) -> bytes:
    return encode({"id": request_id, "ok": True, "result": result})


def error(request_id, code: str, message: str) -> bytes:
    return encode({"id": request_id, "ok": False, "error": {"code": code, "message": message}})


def internal_error(request_id) -> bytes:
    """The answer to a request the server failed on: the details go to its log only, since
    exception text may show paths, configuration or data to a client."""
    return error(request_id, INTERNAL, "the server failed on this request (its log has the details)")


def command_table() -> list[dict]:
    """The function mapper as data (the ``commands`` command's answer and the README's table)."""
    return [{"name": c.name, "id": c.id, "control": c.control, "doc": c.doc,
             "args": {n: {"type": a.kind, "required": a.required, "doc": a.doc} for n, a in c.args.items()}}
            for c in COMMANDS.values()]
