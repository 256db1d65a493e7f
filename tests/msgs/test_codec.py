"""Exact encode/decode of every message type, checked against an independent protobuf decoder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from google.protobuf.json_format import MessageToDict
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from fslam import msgs
from fslam.msgs.samples import sample_message

# Frame is written over Foxglove channels; tests/log/test_frames.py covers it.
TYPES = sorted((n, c) for n, c in msgs.MESSAGE_TYPES.items() if c is not msgs.Frame)


@pytest.mark.parametrize(("name", "cls"), TYPES, ids=[n for n, _ in TYPES])
def test_round_trip_is_exact(name: str, cls: type) -> None:
    """decode(encode(m)) equals m bit for bit, and re-encoding gives the same bytes."""
    codec = msgs.codec_for(cls)
    rng = np.random.default_rng(7)
    for i in range(60):
        m = sample_message(cls, rng, frame=i, stamp_ns=10 * i)
        data = codec.encode(m)
        back = codec.decode(data)
        assert msgs.messages_equal(m, back), f"{name} sample {i}"
        assert codec.encode(back) == data


@pytest.mark.parametrize(("name", "cls"), TYPES, ids=[n for n, _ in TYPES])
def test_schema_decodes_with_mcap_protobuf(name: str, cls: type) -> None:
    """The schema we embed lets the mcap-protobuf decoder (not our code) read the same field values."""
    codec = msgs.codec_for(cls)
    schema = Schema(id=1, name=name, encoding="protobuf", data=codec.schema_data())
    decode = DecoderFactory().decoder_for("protobuf", schema)
    assert decode is not None
    m = sample_message(cls, np.random.default_rng(3), frame=5, stamp_ns=123)
    foreign = decode(codec.encode(m))
    assert foreign.DESCRIPTOR.full_name == name
    as_dict = MessageToDict(foreign, preserving_proto_field_name=True)
    assert int(as_dict.get("frame", 0)) == 5
    assert int(as_dict.get("stamp_ns", 0)) == 123
    first_str = next((f.name for f in dataclasses.fields(cls) if f.type in ("str", str)), None)
    if first_str is not None and getattr(m, first_str):
        assert as_dict[first_str] == getattr(m, first_str)


def test_arrays_keep_dtype_shape_and_bits() -> None:
    """Arrays come back with their dtype, shape and bytes, including NaN payloads and -0.0."""
    T = np.array([[np.nan, -0.0, np.inf, 1e-310]] * 4, dtype=np.float64)
    m = msgs.TrackingResult(
        1, 2, 0, 0, True, T, T.astype(np.float32).astype(np.float64), msgs.TrackStatus.OK, 1, 1, 0.5, -1, ""
    )
    back = msgs.codec_for(msgs.TrackingResult).decode(msgs.codec_for(msgs.TrackingResult).encode(m))
    assert back.T_kf_cam.dtype == np.float64 and back.T_kf_cam.shape == (4, 4)
    assert back.T_kf_cam.tobytes() == T.tobytes()


def test_big_endian_input_is_stored_little_endian() -> None:
    """A big-endian array round-trips to the same values."""
    a = np.arange(12, dtype=">f8").reshape(3, 4)
    m = msgs.PoseUpdate(0, 0, 1, (0,), a, np.ones(1), 0, np.zeros((0, 2), np.int64), np.zeros(0), 0, 0.0, 0.0)
    back = msgs.codec_for(msgs.PoseUpdate).decode(msgs.codec_for(msgs.PoseUpdate).encode(m))
    np.testing.assert_array_equal(back.T_world_kf, a)


def test_wrong_types_are_refused_with_the_field_named() -> None:
    """A float in an int field, a missing required array or a short fixed tuple is an error naming it."""
    codec = msgs.codec_for(msgs.TrackingResult)
    bad = msgs.TrackingResult(
        0, 0, 1.5, -1, False, np.eye(4), np.eye(4), msgs.TrackStatus.OK, 0, 0, 0.0, -1, ""
    )  # type: ignore[arg-type]
    with pytest.raises(msgs.MessageError, match="TrackingResult"):
        codec.encode(bad)
    missing = msgs.TrackingResult(0, 0, 1, -1, False, None, np.eye(4), msgs.TrackStatus.OK, 0, 0, 0.0, -1, "")  # type: ignore[arg-type]
    with pytest.raises(msgs.MessageError, match="T_kf_cam"):
        codec.encode(missing)
    rng = np.random.default_rng(1)
    obs = sample_message(msgs.ObservationSet, rng)
    while not obs.observations:
        obs = sample_message(msgs.ObservationSet, rng)
    node = obs.observations[0]
    short = dataclasses.replace(node, centroid_cam=(0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(msgs.MessageError, match="centroid_cam"):
        msgs.codec_for(msgs.ObservationSet).encode(dataclasses.replace(obs, observations=(node, short)))
    codec = msgs.codec_for(msgs.ObservationSet)
    good = dataclasses.replace(obs, observations=(node,))
    assert msgs.messages_equal(codec.decode(codec.encode(good)), good)


def test_unknown_enum_value_on_decode_is_an_error() -> None:
    """Bytes carrying an enum value this fslam does not know are refused clearly."""
    codec = msgs.codec_for(msgs.TrackingResult)
    pb = codec.to_pb(
        msgs.TrackingResult(0, 0, 0, -1, False, np.eye(4), np.eye(4), msgs.TrackStatus.OK, 0, 0, 0.0, -1, "")
    )
    pb.status = "teleported"
    with pytest.raises(msgs.MessageError, match="teleported"):
        codec.decode(pb.SerializeToString())


def test_mask_is_lossless_at_full_resolution() -> None:
    """Bit-packed masks unpack to the exact boolean image, for sizes that are not multiples of 8."""
    rng = np.random.default_rng(0)
    for h, w in [(480, 640), (7, 13), (1, 1)]:
        m = rng.random((h, w)) < 0.3
        packed = msgs.Mask.from_bool(m)
        assert len(packed.bits) == (h * w + 7) // 8
        np.testing.assert_array_equal(packed.to_bool(), m)
        assert packed.area() == int(m.sum())


def test_every_registered_type_has_frame_and_stamp_and_a_version() -> None:
    """The registry is complete and consistent."""
    for name, cls in msgs.MESSAGE_TYPES.items():
        fields = [f.name for f in dataclasses.fields(cls)]
        assert fields[:2] == ["frame", "stamp_ns"], name
        assert msgs.schema_version(cls) >= 1
        assert msgs.schema_name(cls) == name
