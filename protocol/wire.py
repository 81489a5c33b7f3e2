"""The one msgpack codec of the system: schema-checked encoding and decoding of every message, no pickle."""
from __future__ import annotations

import math
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Union

import msgpack
import numpy as np

SCHEMA_VERSION = 1

_ENVELOPE_KEYS = frozenset({"schema", "kind", "body"})
_ARRAY_KEYS = frozenset({"dtype", "shape", "data"})
_ALLOWED_DTYPE_KINDS = "biufc"  # bool, signed, unsigned, float, complex: no objects
_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1  # what msgpack can carry


class WireError(ValueError):
    """A message that cannot be encoded or decoded. The text names the kind and field."""


class WireLimitError(WireError):
    """A message refused for its size: ``limit`` names the :class:`DecodeLimits` field it broke
    (``"max_bytes"``, ``"max_str_len"``, ...), ``bound`` is that limit and ``size`` what the message had."""

    def __init__(self, text: str, limit: str, bound: int, size: int) -> None:
        super().__init__(text)
        self.limit, self.bound, self.size = limit, bound, size


_MSGPACK_LIMIT = re.compile(r"^(\d+) exceeds (max_(?:str|bin|array|map)_len)\((\d+)\)$")


@dataclass(frozen=True)
class DecodeLimits:
    """Bounds on one message, checked while decoding: ``max_bytes`` before it is unpacked at all, the
    others (msgpack's own ``max_*_len``: bytes of one str or bin, items of one array or map) as each
    header is read, before the object is built. None: no bound beyond the message's own length."""

    max_bytes: int | None = None
    max_str_len: int | None = None
    max_bin_len: int | None = None
    max_array_len: int | None = None
    max_map_len: int | None = None

    def __post_init__(self) -> None:
        for name in ("max_bytes", "max_str_len", "max_bin_len", "max_array_len", "max_map_len"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise WireError(f"DecodeLimits.{name} must be None or an int >= 0, got {value!r}")

        options = {name: value for name in ("max_str_len", "max_bin_len", "max_array_len", "max_map_len")
                   if (value := getattr(self, name)) is not None}
        object.__setattr__(self, "_unpack_options", options)

    @property
    def unpack_options(self) -> dict[str, int]:
        """The msgpack ``unpackb`` keyword arguments of these limits."""
        return self._unpack_options  # type: ignore[attr-defined]


def unpack(data: Any, limits: DecodeLimits | None = None) -> Any:
    """``msgpack.unpackb`` of one message within ``limits``: WireLimitError if over one of them,
    WireError if ``data`` is not bytes or not valid msgpack."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"decode needs bytes, got {_tname(data)}")
    options = {}
    if limits is not None:
        size = data.nbytes if isinstance(data, memoryview) else len(data)
        if limits.max_bytes is not None and size > limits.max_bytes:
            raise WireLimitError(f"message of {size} bytes is over the limit of {limits.max_bytes} bytes",
                                 "max_bytes", limits.max_bytes, size)
        options = limits.unpack_options
    try:
        return msgpack.unpackb(data, raw=False, use_list=True, strict_map_key=True, **options)
    except ValueError as exc:
        over = _MSGPACK_LIMIT.match(str(exc))
        # msgpack bounds every length by len(data) itself: a truncated message breaks those, not ours
        if over and options.get(over[2]) == int(over[3]):
            size, limit, bound = int(over[1]), over[2], int(over[3])
            what = {"max_str_len": "a str of {} bytes", "max_bin_len": "a bin of {} bytes",
                    "max_array_len": "an array of {} items", "max_map_len": "a map of {} items"}[limit]
            raise WireLimitError(f"message holds {what.format(size)}, over the limit of {bound} ({limit})",
                                 limit, bound, size) from None
        raise WireError(f"not a valid msgpack message ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # the parser boundary: truncated, garbage, bad utf-8...
        raise WireError(f"not a valid msgpack message ({type(exc).__name__}: {exc})") from None


def _tname(value: Any) -> str:
    return type(value).__name__


def _le_dtype(dtype: Any) -> np.dtype:
    """Resolve a numeric dtype, in little-endian byte order."""
    dt = np.dtype(dtype)
    if dt.kind not in _ALLOWED_DTYPE_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise WireError(f"dtype {dt} not allowed on the wire (numeric or bool only)")
    return dt.newbyteorder("<")


# ------------------------------------------------------------------ field specs
@dataclass(frozen=True)
class Scalar:
    """A scalar field: ``type`` is float, int, str or bool. ``finite`` forbids NaN/inf."""

    type: type
    finite: bool = False

    def __post_init__(self) -> None:
        if self.type not in (float, int, str, bool):
            raise WireError(f"Scalar type must be float, int, str or bool, got {self.type!r}")

    def encode(self, where: str, value: Any, dims: dict) -> Any:
        t = self.type
        if t is float:
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (float, int, np.floating, np.integer)):
                raise WireError(f"{where}: expected float, got {_tname(value)}")
            value = float(value)
        elif t is int:
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise WireError(f"{where}: expected int, got {_tname(value)}")
            value = int(value)
            if not _INT_MIN <= value <= _INT_MAX:
                raise WireError(f"{where}: int {value} out of the 64-bit range")
        elif t is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise WireError(f"{where}: expected bool, got {_tname(value)}")
            value = bool(value)
        elif not isinstance(value, str):
            raise WireError(f"{where}: expected str, got {_tname(value)}")
        else:
            value = str(value)
        return self.decode(where, value, dims)  # same checks as the receiver

    def decode(self, where: str, obj: Any, dims: dict) -> Any:
        t = self.type
        if t is int:
            ok = isinstance(obj, int) and not isinstance(obj, bool)
        else:
            ok = type(obj) is t
        if not ok:
            raise WireError(f"{where}: expected {t.__name__}, got {_tname(obj)}")
        if t is float and self.finite and not math.isfinite(obj):
            raise WireError(f"{where}: must be finite, got {obj!r}")
        return obj


@dataclass(frozen=True)
class Array:
    """An ndarray field of a fixed dtype. Each ``shape`` entry is an int (exact
    size), ``None`` (any size) or a str (a symbolic size, which must agree across
    all fields of one message). ``finite`` forbids NaN/inf (float/complex dtypes)."""

    dtype: Any
    shape: tuple
    finite: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "dtype", _le_dtype(self.dtype))
        shape = tuple(self.shape)
        for d in shape:
            fixed = isinstance(d, int) and not isinstance(d, bool) and d >= 0
            if not (fixed or d is None or isinstance(d, str)):
                raise WireError(f"Array shape entries must be ints >= 0, None or str, got {d!r}")
        object.__setattr__(self, "shape", shape)

    def encode(self, where: str, value: Any, dims: dict) -> dict:
        if not isinstance(value, np.ndarray):
            raise WireError(f"{where}: expected numpy.ndarray, got {_tname(value)}")
        arr = _check_array(where, value, self.dtype, self.shape, dims, self.finite)
        # A memoryview of the array's own bytes: msgpack copies it once into the message (tobytes()
        # adds a second copy: ~a quarter of the time to encode a 1.2 MB rollout batch).
        return {"dtype": self.dtype.str, "shape": list(arr.shape),
                "data": memoryview(np.ascontiguousarray(arr, dtype=self.dtype).reshape(-1).view(np.uint8))}

    def decode(self, where: str, obj: Any, dims: dict) -> np.ndarray:
        arr = _array_from_wire(where, obj, self.dtype)
        return _check_array(where, arr, self.dtype, self.shape, dims, self.finite)


@dataclass(frozen=True)
class ArrayMap:
    """A dict str -> ndarray of any shape and the given dtype (e.g. a
    parameter broadcast)."""

    dtype: Any
    finite: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "dtype", _le_dtype(self.dtype))

    def _items(self, where: str, value: Any):
        if not isinstance(value, Mapping):
            raise WireError(f"{where}: expected a dict of arrays, got {_tname(value)}")
        for key, item in value.items():
            if not isinstance(key, str):
                raise WireError(f"{where}: keys must be str, got {_tname(key)}")
            yield f"{where}[{key!r}]", key, item

    def encode(self, where: str, value: Any, dims: dict) -> dict:
        out = {}
        for w, key, item in self._items(where, value):
            if not isinstance(item, np.ndarray):
                raise WireError(f"{w}: expected numpy.ndarray, got {_tname(item)}")
            out[key] = Array(self.dtype, (None,) * item.ndim, self.finite).encode(w, item, {})
        return out

    def decode(self, where: str, obj: Any, dims: dict) -> dict:
        out = {}
        for w, key, item in self._items(where, obj):
            arr = _array_from_wire(w, item, self.dtype)
            out[key] = _check_array(w, arr, self.dtype, (None,) * arr.ndim, {}, self.finite)
        return out


@dataclass(frozen=True)
class StrFloatMap:
    """A dict str -> float (e.g. named metrics). ``finite`` forbids NaN/inf."""

    finite: bool = False

    def encode(self, where: str, value: Any, dims: dict) -> dict:
        if not isinstance(value, Mapping):
            raise WireError(f"{where}: expected a dict str -> float, got {_tname(value)}")
        scalar = Scalar(float, self.finite)
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise WireError(f"{where}: keys must be str, got {_tname(key)}")
            out[key] = scalar.encode(f"{where}[{key!r}]", item, dims)
        return out

    def decode(self, where: str, obj: Any, dims: dict) -> dict:
        if not isinstance(obj, dict):
            raise WireError(f"{where}: expected a map str -> float, got {_tname(obj)}")
        scalar = Scalar(float, self.finite)
        out = {}
        for key, item in obj.items():
            if not isinstance(key, str):
                raise WireError(f"{where}: keys must be str, got {_tname(key)}")
            out[key] = scalar.decode(f"{where}[{key!r}]", item, dims)
        return out


FieldSpec = Union[Scalar, Array, ArrayMap, StrFloatMap]


def _array_from_wire(where: str, obj: Any, dtype: np.dtype) -> np.ndarray:
    """Rebuild an array from its wire map; the dtype, shape and byte length must match."""
    if not isinstance(obj, dict) or set(obj) != _ARRAY_KEYS:
        keys = sorted(map(str, obj)) if isinstance(obj, dict) else _tname(obj)
        raise WireError(f"{where}: expected an array map with keys dtype/shape/data, got {keys}")
    if obj["dtype"] != dtype.str:
        raise WireError(f"{where}: dtype {obj['dtype']!r}, expected {dtype.str!r}")
    shape = obj["shape"]
    if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape):
        raise WireError(f"{where}: shape must be a list of ints >= 0, got {shape!r}")
    data = obj["data"]
    if not isinstance(data, bytes):
        raise WireError(f"{where}: data must be bytes, got {_tname(data)}")
    expected = math.prod(shape) * dtype.itemsize
    if len(data) != expected:
        raise WireError(f"{where}: {len(data)} data bytes, expected {expected} "
                        f"for {dtype.str} with shape {tuple(shape)}")
    try:
        return np.frombuffer(data, dtype=dtype).reshape(shape).copy()
    except ValueError as exc:
        raise WireError(f"{where}: cannot build array of shape {tuple(shape)} ({exc})") from None


def _check_array(where: str, arr: np.ndarray, dtype: np.dtype, shape: tuple,
                 dims: dict, finite: bool) -> np.ndarray:
    """Check dtype (byte order aside), shape against the spec, and finiteness.
    Bind symbolic dims in ``dims``."""
    if arr.dtype.newbyteorder("<") != dtype or arr.dtype.fields is not None:
        raise WireError(f"{where}: dtype {arr.dtype}, expected {dtype}")
    if arr.ndim != len(shape):
        raise WireError(f"{where}: {arr.ndim} dims {arr.shape}, expected {len(shape)} dims {shape}")
    for axis, (want, got) in enumerate(zip(shape, arr.shape)):
        if isinstance(want, int) and got != want:
            raise WireError(f"{where}: shape {arr.shape}, expected {shape} (axis {axis})")
        if isinstance(want, str):
            bound = dims.setdefault(want, (got, where))
            if bound[0] != got:
                raise WireError(f"{where}: dim {want!r} is {got} (axis {axis}), "
                                f"but {bound[0]} in {bound[1]}")
    if finite and dtype.kind in "fc" and not np.isfinite(arr).all():
        raise WireError(f"{where}: must be finite, contains NaN or inf")
    return arr


def _spec(value: Any) -> FieldSpec:
    """Accept shorthand: a type (float/int/str/bool) or "str_float_map"."""
    if isinstance(value, (Scalar, Array, ArrayMap, StrFloatMap)):
        return value
    if value in (float, int, str, bool):
        return Scalar(value)
    if value == "str_float_map":
        return StrFloatMap()
    raise WireError(f"not a field spec: {value!r}")


# --------------------------------------------------------------------- schemas
@dataclass(frozen=True)
class MessageSchema:
    """The fields of one message kind: name -> FieldSpec. A type or
    "str_float_map" is accepted as shorthand for Scalar(type) / StrFloatMap()."""

    kind: str
    fields: Mapping[str, Any]

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not self.kind:
            raise WireError(f"schema kind must be a non-empty str, got {self.kind!r}")
        if not isinstance(self.fields, Mapping) or not self.fields:
            raise WireError(f"schema {self.kind!r}: fields must be a non-empty dict")
        fields = {}
        for name, spec in self.fields.items():
            if not isinstance(name, str):
                raise WireError(f"schema {self.kind!r}: field names must be str, got {name!r}")
            try:
                fields[name] = _spec(spec)
            except WireError as exc:
                raise WireError(f"schema {self.kind!r}, field {name!r}: {exc}") from None
        object.__setattr__(self, "fields", types.MappingProxyType(fields))

    def _check_keys(self, keys: Any) -> None:
        keys = set(keys)
        missing = sorted(set(self.fields) - keys)
        extra = sorted(str(k) for k in keys - set(self.fields))
        if missing:
            raise WireError(f"{self.kind}: missing field(s) {missing}")
        if extra:
            raise WireError(f"{self.kind}: unexpected field(s) {extra}")

    def encode_body(self, payload: Any) -> dict:
        if not isinstance(payload, Mapping):
            raise WireError(f"{self.kind}: payload must be a dict, got {_tname(payload)}")
        self._check_keys(payload)
        dims: dict = {}
        return {name: spec.encode(f"{self.kind}.{name}", payload[name], dims)
                for name, spec in self.fields.items()}

    def decode_body(self, body: Any) -> dict:
        if not isinstance(body, dict):
            raise WireError(f"{self.kind}: body must be a map, got {_tname(body)}")
        self._check_keys(body)
        dims: dict = {}
        return {name: spec.decode(f"{self.kind}.{name}", body[name], dims)
                for name, spec in self.fields.items()}


class Codec:
    """Registry of message schemas; encodes and decodes messages of those kinds.

    Wire format, one msgpack map ``{"schema": SCHEMA_VERSION, "kind": <str>, "body": {<field>: <value>}}``.
    Scalars are msgpack scalars; a numpy array is ``{"dtype": "<f4", "shape": [T, N, 92], "data": <raw
    little-endian C-order bytes>}``; an ``ArrayMap`` field maps names to such arrays, a ``StrFloatMap``
    str to float. ``encode`` refuses a bad payload, so a bad message is never sent; ``decode`` refuses
    anything that does not match exactly and never returns a partial result. Every failure is a
    :class:`WireError` naming the kind and the field. Decoded arrays are writable copies that own their
    memory (safe for in-place use and ``torch.from_numpy``).
    """

    def __init__(self, schemas: Any = ()) -> None:
        self._schemas: dict[str, MessageSchema] = {}
        for schema in schemas:
            self.register(schema)

    def register(self, schema: MessageSchema) -> MessageSchema:
        """Add a schema. Registering an equal schema again is a no-op; a different
        schema under a known kind is an error."""
        if not isinstance(schema, MessageSchema):
            raise WireError(f"register needs a MessageSchema, got {_tname(schema)}")
        known = self._schemas.get(schema.kind)
        if known is not None and known != schema:
            raise WireError(f"kind {schema.kind!r} already registered with a different schema")
        self._schemas[schema.kind] = schema
        return schema

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(self._schemas)

    def __contains__(self, kind: object) -> bool:
        return kind in self._schemas

    def schema(self, kind: str) -> MessageSchema:
        try:
            return self._schemas[kind]
        except (KeyError, TypeError):
            raise WireError(f"unknown message kind {kind!r} (known: {sorted(self._schemas)})") from None

    def validate(self, kind: str, payload: Mapping[str, Any]) -> None:
        """Raise WireError if ``payload`` would not encode as ``kind``."""
        self.schema(kind).encode_body(payload)

    def encode(self, kind: str, payload: Mapping[str, Any]) -> bytes:
        """Validate ``payload`` against the schema of ``kind`` and pack it."""
        body = self.schema(kind).encode_body(payload)
        return msgpack.packb({"schema": SCHEMA_VERSION, "kind": kind, "body": body},
                             use_bin_type=True)

    def decode(self, data: bytes, expect: str | None = None, limits: DecodeLimits | None = None) -> dict[str, Any]:
        """Unpack and validate one message. If ``expect`` is given, the message must
        be of that kind. ``limits``: refuse (WireLimitError) a message over them, before it is
        unpacked or before its oversized part is built. Returns the payload dict (the kind is not included)."""
        if expect is not None:
            self.schema(expect)
        msg = unpack(data, limits)
        if not isinstance(msg, dict) or set(msg) != _ENVELOPE_KEYS:
            got = sorted(map(str, msg)) if isinstance(msg, dict) else _tname(msg)
            raise WireError(f"not a message envelope (want keys schema/kind/body, got {got})")
        version, kind = msg["schema"], msg["kind"]
        if type(version) is not int or version != SCHEMA_VERSION:
            raise WireError(f"schema version {version!r}, this codec speaks {SCHEMA_VERSION}")
        if not isinstance(kind, str):
            raise WireError(f"message kind must be a str, got {_tname(kind)}")
        if expect is not None and kind != expect:
            raise WireError(f"expected a {expect!r} message, got {kind!r}")
        return self.schema(kind).decode_body(msg["body"])
