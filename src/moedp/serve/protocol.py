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
    {"id": 7, "ok": false, "error": {"type": "bad_request" | "busy" | "policy_error" | "internal_error",
                                     "message": "..."}}

A numpy array travels as the map {"dtype": "float32", "shape": [8, 7], "bytes": <raw C-order bytes>},
with dtype a numpy name of a plain numeric type (little-endian on the wire). Methods and
their params are documented in moedp.serve.server and docs/robot.md.

Decoding is bounded: before anything is decoded, one pass over the headers (payloads of bin and
str values are skipped, not read) refuses a message of more than MAX_OBJECTS values in all (map
keys included), nested deeper than MAX_DEPTH, with a string longer than MAX_STR_BYTES, an ext value
or a map key that is not a string or an integer. Real messages are a few maps of arrays (tens of
values); the pass stops at the first value past a limit, so a refused message costs at most
MAX_OBJECTS header reads whatever its size.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from moedp.errors import MoedpError

DEFAULT_PORT = 8765
# Large enough for a few 256x256 camera frames; small enough that a bad client cannot make the
# server buffer gigabytes. Bigger frames are refused by the WebSocket layer (close code 1009).
DEFAULT_MAX_MESSAGE_BYTES = 8 * 2**20
DEFAULT_IDLE_TIMEOUT_S = 600.0  # a robot between episodes stays connected; a forgotten socket does not
DEFAULT_MAX_CONNECTIONS = 64
# Requests held at once by all connections (received, not yet answered; each connection holds at
# most one): past this, a large request is answered `busy` before it is decoded. Requests of at
# most SMALL_REQUEST_BYTES (low-dim observations, two 84x84 frames) are always taken.
DEFAULT_MAX_BUFFERED_BYTES = 64 * 2**20
SMALL_REQUEST_BYTES = 64 * 2**10
TOKEN_ENV = (
    "MOEDP_SERVE_TOKEN"  # where `moedp serve` and the client read a token not given on the command line
)
METHODS = ("info", "reset", "step", "act", "override")
ARRAY_KEYS = frozenset({"dtype", "shape", "bytes"})
# An observation is a few keys of arrays: tens of values. A message of millions of tiny values
# (1-byte nils, short strings: ~50 bytes of Python objects and ~0.15 us each to build) would cost
# the server ~400 ms with the GIL held and ~100x its size in memory; the limits refuse it after
# one pass over at most MAX_OBJECTS headers (~2 ms in Python, which lets other threads run).
MAX_OBJECTS = 8192  # values in one message, map keys included (a low-dim key as a list of floats)
MAX_DEPTH = 8  # maps/arrays inside each other (a request: message, params, observation, array, shape)
MAX_STR_BYTES = 1024  # one string (methods, keys, dtype and skill names)
# numeric dtypes only: no object/void/str arrays can be built from a message
ALLOWED_DTYPES = frozenset(
    {
        "bool",
        "uint8",
        "int8",
        "uint16",
        "int16",
        "uint32",
        "int32",
        "uint64",
        "int64",
        "float16",
        "float32",
        "float64",
    }
)


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (the server's no-token rule)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ProtocolError(MoedpError, ValueError):
    """A message that is not valid msgpack, or does not follow the format above."""


def _encode_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.name not in ALLOWED_DTYPES:
            raise TypeError(
                f"cannot send an array of dtype {obj.dtype}; expected one of {sorted(ALLOWED_DTYPES)}"
            )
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
        raise ProtocolError(
            f"array of dtype {dtype} and shape {shape} needs {expected} bytes, got {len(raw)}"
        )
    array = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape)
    # native order without a copy where it already is (a read-only view of the message's bytes:
    # the server copies what it keeps, the client hands out copies)
    return array if array.dtype.isnative else array.astype(dtype)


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


# msgpack's fixed-size values: first byte -> bytes in all (nil, bools, floats, ints of 8-64 bits)
_FIXED_SIZE = {
    0xC0: 1,
    0xC2: 1,
    0xC3: 1,
    0xCA: 5,
    0xCB: 9,
    0xCC: 2,
    0xCD: 3,
    0xCE: 5,
    0xCF: 9,
    0xD0: 2,
    0xD1: 3,
    0xD2: 5,
    0xD3: 9,
}
_INT_TYPES = frozenset({0xCC, 0xCD, 0xCE, 0xCF, 0xD0, 0xD1, 0xD2, 0xD3})
# first byte -> (kind, length field size): str/bin/array/map with a 1, 2 or 4-byte big-endian length
_SIZED = {
    0xD9: ("str", 1),
    0xDA: ("str", 2),
    0xDB: ("str", 4),
    0xC4: ("bin", 1),
    0xC5: ("bin", 2),
    0xC6: ("bin", 4),
    0xDC: ("array", 2),
    0xDD: ("array", 4),
    0xDE: ("map", 2),
    0xDF: ("map", 4),
}


def check_shape(data: bytes) -> None:
    """Walk the msgpack headers of `data` without building any object: ProtocolError at the first
    value past MAX_OBJECTS, MAX_DEPTH or MAX_STR_BYTES, an ext value, a map key that is neither a
    string nor an integer, a truncated message or bytes after the first value."""
    end, pos, objects = len(data), 0, 0
    left, in_map = 1, False  # values still to read in the innermost open container, and its kind
    stack: list[tuple[int, bool]] = []
    while True:
        if left == 0:
            if not stack:
                break
            left, in_map = stack.pop()
            continue
        is_key = in_map and left % 2 == 0  # a map of n entries holds 2n values: key, value, ...
        left -= 1
        objects += 1
        if objects > MAX_OBJECTS:
            raise ProtocolError(f"a message may hold at most {MAX_OBJECTS} values (map keys included)")
        if pos >= end:
            raise ProtocolError("not valid msgpack (the message ends inside a value)")
        first = data[pos]
        if first <= 0x7F or first >= 0xE0:  # fixint
            pos += 1
            continue
        if is_key and not (0xA0 <= first <= 0xBF or first in (0xD9, 0xDA, 0xDB) or first in _INT_TYPES):
            raise ProtocolError(f"map keys must be strings or integers (byte {first:#04x} at offset {pos})")
        count = -1
        if first <= 0x8F:  # fixmap
            kind, count, pos = "map", first & 0x0F, pos + 1
        elif first <= 0x9F:  # fixarray
            kind, count, pos = "array", first & 0x0F, pos + 1
        elif first <= 0xBF:  # fixstr
            kind, count, pos = "str", first & 0x1F, pos + 1
        elif first in _FIXED_SIZE:
            pos += _FIXED_SIZE[first]
            continue
        elif first in _SIZED:
            kind, width = _SIZED[first]
            if pos + 1 + width > end:
                raise ProtocolError("not valid msgpack (the message ends inside a header)")
            count = int.from_bytes(data[pos + 1 : pos + 1 + width], "big")
            pos += 1 + width
        elif first == 0xC1:
            raise ProtocolError(f"not valid msgpack (byte 0xc1 at offset {pos})")
        else:  # 0xc7-0xc9, 0xd4-0xd8: no real client sends ext values (timestamps, custom types)
            raise ProtocolError(f"msgpack ext values are not accepted (byte {first:#04x} at offset {pos})")
        if kind == "str" or kind == "bin":
            if kind == "str" and count > MAX_STR_BYTES:
                raise ProtocolError(f"a string may be at most {MAX_STR_BYTES} bytes, got one of {count}")
            pos += count
            continue
        if len(stack) + 1 > MAX_DEPTH:
            raise ProtocolError(f"maps and arrays may nest at most {MAX_DEPTH} deep")
        values = 2 * count if kind == "map" else count
        if objects + values > MAX_OBJECTS:  # refused from the header alone
            raise ProtocolError(f"a message may hold at most {MAX_OBJECTS} values (map keys included)")
        stack.append((left, in_map))
        left, in_map = values, kind == "map"
    if pos > end:
        raise ProtocolError("not valid msgpack (the message ends inside a value)")
    if pos < end:
        raise ProtocolError(f"{end - pos} bytes after the message's map")


def unpack(data: bytes | str) -> dict[str, Any]:
    """Decode one message within the limits above; ProtocolError for anything that is not a
    msgpack map or exceeds them (refused before any object is built)."""
    data = _binary(data)
    check_shape(data)
    try:
        message = msgpack.unpackb(
            data,
            object_hook=_decode_array,
            raw=False,
            strict_map_key=False,
            max_str_len=MAX_STR_BYTES,
            max_array_len=MAX_OBJECTS,
            max_map_len=MAX_OBJECTS,
        )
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
        raise ValueError(
            "the token must be non-empty printable text (any UTF-8) without leading or trailing spaces"
        )


def reply(request_id: Any, result: dict[str, Any]) -> dict[str, Any]:
    return {"id": request_id, "ok": True, "result": result}


def error_reply(request_id: Any, kind: str, message: str) -> dict[str, Any]:
    return {"id": request_id, "ok": False, "error": {"type": kind, "message": message}}
