"""Wire format of `moedp serve`: msgpack messages over WebSocket binary frames.

Any language with msgpack and WebSocket can talk to the server. Every message is one map.

A server with a token checks it in the WebSocket opening handshake, before any message:
the client sends the HTTP header `Authorization: Bearer <token>` (the token's UTF-8 bytes);
a missing or wrong one gets HTTP 401 and no connection, so an unauthenticated client never
gets a message decoded.

Request::

    {"id": 7, "method": "act", "params": {...}}

Reply (same id)::

    {"id": 7, "ok": true,  "result": {...}}
    {"id": 7, "ok": false, "error": {"type": "bad_request" | "policy_error" | "internal_error", "message": "..."}}

A numpy array travels as the map {"dtype": "float32", "shape": [8, 7], "bytes": <raw C-order bytes>},
with dtype a numpy name of a plain numeric type (little-endian on the wire). Methods and
their params are documented in moedp.serve.server and docs/robot.md.

Decoding is bounded: at most MAX_CONTAINERS maps and arrays in all, each of at most
MAX_CONTAINER_LEN entries (msgpack itself refuses nesting deeper than its stack).
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

DEFAULT_PORT = 8765
# Large enough for a few 256x256 camera frames; small enough that a bad client cannot make the
# server buffer gigabytes. Bigger frames are refused by the WebSocket layer (close code 1009).
DEFAULT_MAX_MESSAGE_BYTES = 8 * 2**20
DEFAULT_IDLE_TIMEOUT_S = 600.0  # a robot between episodes stays connected; a forgotten socket does not
DEFAULT_MAX_CONNECTIONS = 64
TOKEN_ENV = "MOEDP_SERVE_TOKEN"  # where `moedp serve` and the client read a token not given on the command line
METHODS = ("info", "reset", "step", "act", "override")
ARRAY_KEYS = frozenset({"dtype", "shape", "bytes"})
# An observation is a few keys of arrays: tens of maps. The limits stop a message of millions of
# tiny maps or empty lists (~60 bytes of Python objects per wire byte) after a few ms.
MAX_CONTAINERS = 1024  # maps + arrays in one message
MAX_CONTAINER_LEN = 65536  # entries of one map or array (a low-dim key sent as a list of floats)
# numeric dtypes only: no object/void/str arrays can be built from a message
ALLOWED_DTYPES = frozenset({"bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64",
                            "float16", "float32", "float64"})


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (the server's no-token rule)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ProtocolError(ValueError):
    """A message that is not valid msgpack, or does not follow the format above."""


def _encode_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.name not in ALLOWED_DTYPES:
            raise TypeError(f"cannot send an array of dtype {obj.dtype}; expected one of {sorted(ALLOWED_DTYPES)}")
        array = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        return {"dtype": obj.dtype.name, "shape": list(array.shape), "bytes": array.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} in a moedp message")


def _decode_array(obj: dict) -> Any:
    """A map with exactly the keys dtype, shape, bytes is an array; any other map stays a dict."""
    if obj.keys() != ARRAY_KEYS:
        return obj
    dtype, shape, raw = obj["dtype"], obj["shape"], obj["bytes"]
    if dtype not in ALLOWED_DTYPES:
        raise ProtocolError(f"array dtype {dtype!r} not allowed; expected one of {sorted(ALLOWED_DTYPES)}")
    if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise ProtocolError(f"array shape must be a list of non-negative ints, got {shape!r}")
    if not isinstance(raw, bytes):
        raise ProtocolError("array 'bytes' must be a msgpack bin value")
    expected = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    if len(raw) != expected:
        raise ProtocolError(f"array of dtype {dtype} and shape {shape} needs {expected} bytes, got {len(raw)}")
    return np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape).astype(dtype)  # a writable, native-order copy


def pack(message: dict[str, Any]) -> bytes:
    return msgpack.packb(message, default=_encode_default, use_bin_type=True)


def _is_map(type_byte: int) -> bool:
    return 0x80 <= type_byte <= 0x8F or type_byte in (0xDE, 0xDF)


def _binary(data: bytes | str) -> bytes:
    if isinstance(data, str):
        raise ProtocolError("expected a binary WebSocket frame holding msgpack, got a text frame")
    if not data or data[0] == 0xC1:  # 0xc1: the one byte msgpack never uses
        raise ProtocolError(f"not valid msgpack (starts with {data[:1]!r})")
    if not _is_map(data[0]):
        raise ProtocolError(f"a message must be a msgpack map, got one starting with byte {data[0]:#04x}")
    return data


class _Budget:
    """Counts the maps and arrays one decode builds; past MAX_CONTAINERS it stops the decode."""

    def __init__(self):
        self.containers = 0

    def _spend(self) -> None:
        self.containers += 1
        if self.containers > MAX_CONTAINERS:
            raise ProtocolError(f"a message may hold at most {MAX_CONTAINERS} maps and arrays")

    def map(self, obj: dict) -> Any:
        self._spend()
        return _decode_array(obj)

    def array(self, obj: list) -> list:
        self._spend()
        return obj


def unpack(data: bytes | str) -> dict[str, Any]:
    """Decode one message within the limits above; ProtocolError for anything that is not a
    msgpack map or exceeds them."""
    data = _binary(data)
    budget = _Budget()
    try:
        message = msgpack.unpackb(data, object_hook=budget.map, list_hook=budget.array, raw=False,
                                  strict_map_key=False, max_array_len=MAX_CONTAINER_LEN,
                                  max_map_len=MAX_CONTAINER_LEN)
    except ProtocolError:
        raise
    except Exception as err:  # msgpack raises several unrelated types for corrupt input
        raise ProtocolError(f"not valid msgpack ({type(err).__name__}: {err})") from None
    if not isinstance(message, dict):
        raise ProtocolError(f"a message must be a msgpack map, got {type(message).__name__}")
    return message


def request(method: str, params: dict[str, Any] | None = None, request_id: int = 0) -> dict[str, Any]:
    return {"id": request_id, "method": method, "params": params or {}}


def authorization_header(token: str) -> str:
    return f"Bearer {token}"


def check_token(token: str) -> None:
    """A token must travel in an HTTP header: printable (any language), no outer whitespace."""
    if not token or not token.isprintable() or token != token.strip():
        raise ValueError("the token must be non-empty printable text (any UTF-8) without leading or trailing spaces")


def reply(request_id: Any, result: dict[str, Any]) -> dict[str, Any]:
    return {"id": request_id, "ok": True, "result": result}


def error_reply(request_id: Any, kind: str, message: str) -> dict[str, Any]:
    return {"id": request_id, "ok": False, "error": {"type": kind, "message": message}}
