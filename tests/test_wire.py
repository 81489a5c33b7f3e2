"""protocol.wire codec and protocol.messages: round trips and every rejection case."""
import math
import tracemalloc

import msgpack
import numpy as np
import pytest

from balancer import RewardBalancer, RewardReport, Weights
from protocol.messages import (decode_report, decode_weights, encode_report, make_codec,
                               encode_weights)
from protocol.wire import (SCHEMA_VERSION, Array, ArrayMap, Codec, DecodeLimits, MessageSchema, Scalar,
                           StrFloatMap, WireError, WireLimitError)

ROLLOUT = MessageSchema("rollout", {
    "actor_id": str,
    "obs": Array(np.float32, ("T", "N", 92), finite=True),
    "actions": Array(np.float32, ("T", "N", 28)),
    "done": Array(np.bool_, ("T", "N")),
    "ids": Array(np.int64, (None,)),
})
SCALARS = MessageSchema("scalars", {
    "x": float, "fx": Scalar(float, finite=True), "n": int, "s": str, "flag": bool,
    "stats": "str_float_map",
})
PARAMS = MessageSchema("params", {"version": int, "params": ArrayMap(np.float32, finite=True)})


@pytest.fixture
def codec():
    return Codec([ROLLOUT, SCALARS, PARAMS])


def rollout(T=3, N=2, **over):
    rng = np.random.default_rng(0)
    msg = {
        "actor_id": "a0",
        "obs": rng.standard_normal((T, N, 92)).astype(np.float32),
        "actions": rng.standard_normal((T, N, 28)).astype(np.float32),
        "done": rng.random((T, N)) < 0.3,
        "ids": np.arange(5, dtype=np.int64),
    }
    msg.update(over)
    return msg


def scalars(**over):
    msg = {"x": math.nan, "fx": -1.5, "n": -(2**63), "s": "héllo", "flag": True,
           "stats": {"loss": 0.25, "kl": math.inf}}
    msg.update(over)
    return msg


def envelope(kind, body, schema=SCHEMA_VERSION):
    return msgpack.packb({"schema": schema, "kind": kind, "body": body}, use_bin_type=True)


def body_of(data):
    return msgpack.unpackb(data, raw=False)["body"]


# ----------------------------------------------------------------- round trips
def test_scalar_round_trip(codec):
    out = codec.decode(codec.encode("scalars", scalars()), expect="scalars")
    assert math.isnan(out.pop("x"))
    assert out == {"fx": -1.5, "n": -(2**63), "s": "héllo", "flag": True,
                   "stats": {"loss": 0.25, "kl": math.inf}}
    assert type(out["fx"]) is float and type(out["n"]) is int and type(out["flag"]) is bool


def test_int_to_float_field_and_numpy_scalars_are_normalised(codec):
    out = codec.decode(codec.encode("scalars", scalars(x=3, fx=np.float32(2.5), n=np.int16(7))))
    assert (out["x"], out["fx"], out["n"]) == (3.0, 2.5, 7)
    assert type(out["x"]) is float and type(out["n"]) is int


def test_rollout_round_trip_with_symbolic_dims(codec):
    msg = rollout(T=4, N=3)
    out = codec.decode(codec.encode("rollout", msg))
    assert out.keys() == msg.keys()
    for key in ("obs", "actions", "done", "ids"):
        assert out[key].dtype == msg[key].dtype
        assert out[key].shape == msg[key].shape
        np.testing.assert_array_equal(out[key], msg[key])


def test_decoded_arrays_are_writable_copies(codec):
    out = codec.decode(codec.encode("rollout", rollout()))
    assert out["obs"].flags.writeable and out["obs"].flags.c_contiguous
    out["obs"][0, 0, 0] = 42.0


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.int8, np.uint8,
                                   np.int32, np.uint64, np.bool_, np.complex64])
@pytest.mark.parametrize("shape", [(), (0,), (5,), (2, 3), (2, 0, 4), (1, 2, 3, 4)])
def test_array_dtypes_and_shapes_round_trip(dtype, shape):
    codec = Codec([MessageSchema("a", {"x": Array(dtype, (None,) * len(shape))})])
    x = (np.arange(math.prod(shape)) % 3).astype(dtype).reshape(shape)
    out = codec.decode(codec.encode("a", {"x": x}), expect="a")["x"]
    assert out.dtype == np.dtype(dtype) and out.shape == shape
    np.testing.assert_array_equal(out, x)


def test_non_contiguous_and_big_endian_arrays_are_sent_little_endian_c_order():
    codec = Codec([MessageSchema("a", {"x": Array("<f4", (3, 2))})])
    x = np.arange(6, dtype=">f4").reshape(2, 3).T  # big-endian, Fortran-ordered view
    data = codec.encode("a", {"x": x})
    wire = body_of(data)["x"]
    assert wire["dtype"] == "<f4" and wire["shape"] == [3, 2]
    assert wire["data"] == np.ascontiguousarray(x, dtype="<f4").tobytes()
    np.testing.assert_array_equal(codec.decode(data)["x"], x)


def test_param_dict_round_trip(codec):
    params = {"pi.w": np.ones((4, 3), np.float32), "pi.b": np.zeros(3, np.float32),
              "log_std": np.full((), -1.0, np.float32), "empty": np.zeros((0, 7), np.float32)}
    out = codec.decode(codec.encode("params", {"version": 9, "params": params}), expect="params")
    assert out["version"] == 9 and list(out["params"]) == list(params)
    for name, arr in params.items():
        assert out["params"][name].dtype == np.float32
        np.testing.assert_array_equal(out["params"][name], arr)


def test_envelope_carries_version_and_kind(codec):
    msg = msgpack.unpackb(codec.encode("scalars", scalars()), raw=False)
    assert msg["schema"] == SCHEMA_VERSION == 1 and msg["kind"] == "scalars"


# ----------------------------------------------------------- decode rejections
def test_truncated_bytes(codec):
    data = codec.encode("rollout", rollout())
    for cut in (1, len(data) // 2, len(data) - 1):
        with pytest.raises(WireError, match="msgpack"):
            codec.decode(data[:cut])


@pytest.mark.parametrize("garbage", [b"", b"\xc1", b"hello world", b"\x93\x01\x02\x03",
                                     msgpack.packb(3), msgpack.packb({"a": 1})])
def test_garbage(codec, garbage):
    with pytest.raises(WireError):
        codec.decode(garbage)


def test_trailing_bytes_and_non_bytes_rejected(codec):
    data = codec.encode("scalars", scalars())
    with pytest.raises(WireError):
        codec.decode(data + b"\x00")
    with pytest.raises(WireError, match="bytes"):
        codec.decode("not bytes")


@pytest.mark.parametrize("version", [0, 2, "1", True, 1.0, None])
def test_wrong_schema_version(codec, version):
    body = body_of(codec.encode("scalars", scalars()))
    with pytest.raises(WireError, match="schema version"):
        codec.decode(envelope("scalars", body, schema=version))


def test_unknown_and_unexpected_kind(codec):
    data = codec.encode("scalars", scalars())
    with pytest.raises(WireError, match="unknown message kind 'nope'"):
        codec.decode(envelope("nope", body_of(data)))
    with pytest.raises(WireError, match="expected a 'rollout' message, got 'scalars'"):
        codec.decode(data, expect="rollout")
    with pytest.raises(WireError, match="unknown"):
        codec.decode(data, expect="nope")
    with pytest.raises(WireError, match="unknown"):
        codec.encode("nope", {})


def test_missing_and_extra_field_on_decode(codec):
    body = body_of(codec.encode("scalars", scalars()))
    missing = dict(body)
    del missing["flag"]
    with pytest.raises(WireError, match=r"scalars: missing field\(s\) \['flag'\]"):
        codec.decode(envelope("scalars", missing))
    with pytest.raises(WireError, match=r"scalars: unexpected field\(s\) \['zzz'\]"):
        codec.decode(envelope("scalars", {**body, "zzz": 1}))


@pytest.mark.parametrize("field,value", [
    ("n", True), ("n", 1.0), ("n", "1"), ("x", 1), ("x", "1.0"), ("s", b"bytes"),
    ("flag", 1), ("stats", [0.1]), ("stats", {"a": 1}), ("stats", {"a": True}),
])
def test_wrong_scalar_types_on_decode(codec, field, value):
    body = body_of(codec.encode("scalars", scalars()))
    body[field] = value
    with pytest.raises(WireError, match=f"scalars.{field}"):
        codec.decode(envelope("scalars", body))


def test_nan_in_finite_field_on_decode(codec):
    body = body_of(codec.encode("scalars", scalars()))
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(WireError, match="scalars.fx: must be finite"):
            codec.decode(envelope("scalars", {**body, "fx": bad}))
    obs = rollout()["obs"]
    obs[1, 1, 5] = np.nan
    body = body_of(Codec([MessageSchema("rollout", {**ROLLOUT.fields,
                                                    "obs": Array(np.float32, ("T", "N", 92))})])
                   .encode("rollout", rollout(obs=obs)))
    with pytest.raises(WireError, match="rollout.obs: must be finite"):
        codec.decode(envelope("rollout", body))


def _tamper(codec, field, **changes):
    body = body_of(codec.encode("rollout", rollout()))
    body[field] = {**body[field], **changes}
    return envelope("rollout", body)


def test_wrong_dtype_on_decode(codec):
    with pytest.raises(WireError, match="rollout.obs: dtype '<f8'"):
        codec.decode(_tamper(codec, "obs", dtype="<f8"))
    with pytest.raises(WireError, match="rollout.obs: dtype"):
        codec.decode(_tamper(codec, "obs", dtype=">f4"))


def test_wrong_shape_on_decode(codec):
    bad = np.zeros((3, 2, 91), np.float32).tobytes()
    with pytest.raises(WireError, match=r"rollout.obs: shape \(3, 2, 91\)"):
        codec.decode(_tamper(codec, "obs", shape=[3, 2, 91], data=bad))
    with pytest.raises(WireError, match="rollout.obs: 2 dims"):
        codec.decode(_tamper(codec, "obs", shape=[6, 92]))
    with pytest.raises(WireError, match="rollout.obs: shape must be"):
        codec.decode(_tamper(codec, "obs", shape=[3, -2, 92]))


def test_inconsistent_symbolic_dims_on_decode(codec):
    bad = np.zeros((4, 2, 28), np.float32).tobytes()
    with pytest.raises(WireError, match="rollout.actions: dim 'T' is 4 .* but 3 in rollout.obs"):
        codec.decode(_tamper(codec, "actions", shape=[4, 2, 28], data=bad))


def test_byte_length_mismatch_on_decode(codec):
    data = codec.encode("rollout", rollout())
    for change in (b"\x00", b""):
        body = body_of(data)
        raw = body["obs"]["data"]
        body["obs"]["data"] = raw + change if change else raw[:-1]
        with pytest.raises(WireError, match="rollout.obs: .* data bytes, expected"):
            codec.decode(envelope("rollout", body))


def test_array_map_structure_on_decode(codec):
    body = body_of(codec.encode("rollout", rollout()))
    with pytest.raises(WireError, match="rollout.obs: expected an array map"):
        codec.decode(envelope("rollout", {**body, "obs": [1, 2, 3]}))
    with pytest.raises(WireError, match="rollout.obs: data must be bytes"):
        codec.decode(_tamper(codec, "obs", data="text"))


def test_param_dict_bad_entry_on_decode(codec):
    params = {"w": np.ones((2, 2), np.float32)}
    body = body_of(codec.encode("params", {"version": 1, "params": params}))
    body["params"]["w"]["dtype"] = "<f8"
    with pytest.raises(WireError, match=r"params.params\['w'\]: dtype"):
        codec.decode(envelope("params", body))


# ----------------------------------------------------------- encode rejections
@pytest.mark.parametrize("field,value", [
    ("n", True), ("n", np.bool_(True)), ("n", 1.0), ("n", 2**64), ("x", True), ("x", "1.0"),
    ("s", 3), ("flag", 1), ("fx", math.nan), ("stats", {"a": "b"}), ("stats", {1: 0.5}),
])
def test_bad_scalars_refused_on_encode(codec, field, value):
    with pytest.raises(WireError, match=f"scalars.{field}"):
        codec.encode("scalars", scalars(**{field: value}))


@pytest.mark.parametrize("over,match", [
    (dict(obs=np.zeros((3, 2, 92), np.float64)), "rollout.obs: dtype"),
    (dict(obs=[[0.0]]), "rollout.obs: expected numpy.ndarray"),
    (dict(obs=np.zeros((3, 2, 91), np.float32)), r"rollout.obs: shape"),
    (dict(actions=np.zeros((4, 2, 28), np.float32)), "rollout.actions: dim 'T'"),
    (dict(done=np.zeros((3, 5), bool)), "rollout.done: dim 'N'"),
    (dict(obs=np.full((3, 2, 92), np.inf, np.float32)), "rollout.obs: must be finite"),
    (dict(ids=np.zeros(5, np.int32)), "rollout.ids: dtype"),
])
def test_bad_arrays_refused_on_encode(codec, over, match):
    with pytest.raises(WireError, match=match):
        codec.encode("rollout", rollout(**over))


def test_missing_extra_and_non_dict_payload_refused_on_encode(codec):
    msg = rollout()
    del msg["ids"]
    with pytest.raises(WireError, match="missing"):
        codec.encode("rollout", msg)
    with pytest.raises(WireError, match="unexpected"):
        codec.encode("rollout", rollout(extra=1))
    with pytest.raises(WireError, match="dict"):
        codec.encode("rollout", [1, 2])
    with pytest.raises(WireError, match=r"params.params\['b'\]: must be finite"):
        codec.encode("params", {"version": 1, "params": {"b": np.array([np.nan], np.float32)}})


# ------------------------------------------------------------------- registry
def test_schema_definition_errors_and_registry():
    with pytest.raises(WireError):
        Array(object, (3,))
    with pytest.raises(WireError):
        Array(np.float32, (3.0,))
    with pytest.raises(WireError):
        MessageSchema("x", {"a": list})
    with pytest.raises(WireError):
        Scalar(bytes)
    codec = Codec([SCALARS])
    codec.register(MessageSchema("scalars", dict(SCALARS.fields)))  # equal: no-op
    with pytest.raises(WireError, match="already registered"):
        codec.register(MessageSchema("scalars", {"x": float}))
    assert codec.kinds == ("scalars",) and "scalars" in codec and "rollout" not in codec
    assert "scalars" not in Codec()  # codecs do not share state


# ------------------------------------------------------------------- messages
def test_reward_report_round_trip():
    r = RewardReport(actor_id="actor-3", seq=41, task=0.31, style=0.74, count=512,
                     weights_version=7)
    data = encode_report(r)
    assert decode_report(data) == r
    assert make_codec().decode(data, expect="reward_report")["count"] == 512


def test_weights_round_trip_from_balancer():
    b = RewardBalancer()
    b.report(task=0.3, style=0.1, count=1)
    w = b.step(5000)
    u = decode_weights(encode_weights(w))
    assert u == w and isinstance(u, Weights)


def test_messages_reject_bad_values_and_wrong_kind():
    with pytest.raises(WireError, match="reward_report.task: must be finite"):
        encode_report(RewardReport("a", 1, math.nan, 0.1, 1, 0))
    with pytest.raises(WireError, match="reward_report.count"):
        encode_report(RewardReport("a", 1, 0.1, 0.1, True, 0))
    with pytest.raises(WireError, match="reward_report.actor_id"):
        encode_report(RewardReport(3, 1, 0.1, 0.1, 1, 0))
    with pytest.raises(WireError, match="expected a 'weights' message"):
        decode_weights(encode_report(RewardReport("a", 1, 0.1, 0.1, 1, 0)))
    body = body_of(encode_weights(Weights(0.5, 0.5, 1, "initial", 0)))
    body["style"] = math.inf
    with pytest.raises(WireError, match="weights.style: must be finite"):
        decode_weights(envelope("weights", body))


def test_messages_with_an_extended_codec():
    codec = make_codec(ROLLOUT)
    r = RewardReport("a", 1, 0.1, 0.2, 3, 0)
    assert decode_report(encode_report(r, codec), codec) == r
    assert codec.decode(codec.encode("rollout", rollout()))["actor_id"] == "a0"
    assert "rollout" not in make_codec()


# ----------------------------------------------------------------- decode limits
@pytest.mark.parametrize("limits,limit,size", [
    (DecodeLimits(max_bytes=100), "max_bytes", None),
    (DecodeLimits(max_str_len=4), "max_str_len", 6),  # the first str: the envelope key "schema"
    (DecodeLimits(max_map_len=2), "max_map_len", 3),  # the envelope
    (DecodeLimits(max_array_len=0), None, None),  # a scalars message holds no array: not over
])
def test_decode_limits_refuse_a_message_over_them_naming_the_limit(codec, limits, limit, size):
    data = codec.encode("scalars", scalars())
    if limit is None:
        assert codec.decode(data, limits=limits)["s"] == "héllo"
        return
    with pytest.raises(WireLimitError) as err:
        codec.decode(data, limits=limits)
    assert err.value.limit == limit
    assert err.value.size == (len(data) if size is None else size)
    assert str(err.value.bound) in str(err.value) and "limit" in str(err.value)


def test_decode_limits_on_arrays_and_bins(codec):
    data = codec.encode("rollout", rollout(T=3, N=2))
    assert codec.decode(data, limits=DecodeLimits(max_bin_len=3 * 2 * 92 * 4, max_array_len=3))["obs"].shape == (3, 2, 92)
    with pytest.raises(WireLimitError, match=r"a bin of 2208 bytes, over the limit of 2207 \(max_bin_len\)"):
        codec.decode(data, limits=DecodeLimits(max_bin_len=3 * 2 * 92 * 4 - 1))
    with pytest.raises(WireLimitError, match="an array of 3 items"):
        codec.decode(data, limits=DecodeLimits(max_array_len=2))


def test_a_truncated_message_under_limits_is_a_decode_error_not_a_limit(codec):
    data = codec.encode("rollout", rollout())
    for cut in (1, len(data) // 2, len(data) - 1):
        with pytest.raises(WireError, match="msgpack") as err:
            codec.decode(data[:cut], limits=DecodeLimits(max_bytes=len(data), max_bin_len=len(data)))
        assert not isinstance(err.value, WireLimitError)


def test_decode_limits_bite_before_the_oversized_str_is_built(codec):
    data = codec.encode("scalars", scalars(s="x" * (8 * 2**20)))  # an 8 MB str
    tracemalloc.start()
    try:
        with pytest.raises(WireLimitError, match="max_str_len"):
            codec.decode(data, limits=DecodeLimits(max_str_len=512))
        limited_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        assert len(codec.decode(data)["s"]) == 8 * 2**20  # the control: unlimited, it is built
        unlimited_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert limited_peak < 64 * 1024
    assert unlimited_peak > 8 * 2**20


def test_decode_limits_validation_and_bytes_like_input(codec):
    for bad in (-1, 1.5, True):
        with pytest.raises(WireError, match="max_bytes"):
            DecodeLimits(max_bytes=bad)
    data = codec.encode("scalars", scalars())
    for form in (bytearray(data), memoryview(data)):
        assert codec.decode(form, limits=DecodeLimits(max_bytes=len(data)))["n"] == -(2**63)
        with pytest.raises(WireLimitError, match="max_bytes|bytes is over"):
            codec.decode(form, limits=DecodeLimits(max_bytes=len(data) - 1))
    with pytest.raises(WireError, match="needs bytes"):
        codec.decode("text", limits=DecodeLimits(max_bytes=10))


def test_decode_report_takes_limits():
    data = encode_report(RewardReport("a" * 600, 1, 0.1, 0.2, 3, 0))
    assert decode_report(data, limits=DecodeLimits(max_str_len=600)).actor_id == "a" * 600
    with pytest.raises(WireLimitError, match="a str of 600 bytes"):
        decode_report(data, limits=DecodeLimits(max_str_len=599))
