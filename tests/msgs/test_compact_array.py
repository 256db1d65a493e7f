"""Compact label arrays (``fslam.CompactArray``): the ground-truth masks, stored small and exact."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from fslam import msgs


@dataclass(frozen=True, eq=False)
class GtMasksV1:
    """The v1 layout of ``GroundTruthMasks``: the same fields as plain ``fslam.Array``s."""

    frame: int
    stamp_ns: int
    instance: np.ndarray
    role: np.ndarray


def _labels(rng: np.random.Generator, h: int, w: int, max_id: int) -> np.ndarray:
    """A piecewise-constant H×W int32 label image (boxes of ids on a zero background)."""
    out = np.zeros((h, w), dtype=np.int32)
    for _ in range(12):
        y0, x0 = int(rng.integers(0, h - 1)), int(rng.integers(0, w - 1))
        y1, x1 = int(rng.integers(y0 + 1, h + 1)), int(rng.integers(x0 + 1, w + 1))
        out[y0:y1, x0:x1] = int(rng.integers(1, max_id + 1))
    out[0, 0] = max_id
    return out


def _masks(max_id: int, seed: int = 0) -> msgs.GroundTruthMasks:
    inst = _labels(np.random.default_rng(seed), 480, 640, max_id)
    role = (inst % 4).astype(np.uint8)
    return msgs.GroundTruthMasks(3, 99, inst, role)


@pytest.mark.parametrize(("max_id", "stored"), [(83, "|u1"), (255, "|u1"), (256, "<u2"), (70_000, "")])
def test_ids_are_stored_in_the_smallest_unsigned_dtype_and_decode_exactly(max_id: int, stored: str) -> None:
    """Instance ids narrow to u1/u2 by their maximum (not to u4: no narrower than int32); exact decode."""
    m = _masks(max_id)
    codec = msgs.codec_for(msgs.GroundTruthMasks)
    pb = codec.to_pb(m)
    assert pb.instance.stored_dtype == stored
    assert pb.instance.codec == "zstd"
    back = codec.decode(codec.encode(m))
    assert back.instance.dtype == np.int32 and back.role.dtype == np.uint8
    assert back.instance.shape == (480, 640)
    assert np.array_equal(back.instance, m.instance) and np.array_equal(back.role, m.role)
    assert not back.instance.flags.writeable


def test_ground_truth_masks_are_small() -> None:
    """A 640×480 label image takes a few kB instead of the 1.5 MB of raw int32 + uint8."""
    data = msgs.codec_for(msgs.GroundTruthMasks).encode(_masks(83))
    assert len(data) < 20_000, len(data)


def test_negative_and_wide_values_are_kept_without_narrowing() -> None:
    """Negative ids and values beyond u4 stay in their own dtype and still round-trip."""
    inst = _labels(np.random.default_rng(1), 30, 40, 9).astype(np.int64)
    inst[2, 3] = -5
    role = np.full((30, 40), 2**40, dtype=np.int64)
    m = msgs.GroundTruthMasks(0, 0, inst, role)
    codec = msgs.codec_for(msgs.GroundTruthMasks)
    pb = codec.to_pb(m)
    assert pb.instance.stored_dtype == "" and pb.role.stored_dtype == ""
    assert msgs.messages_equal(codec.decode(codec.encode(m)), m)


@pytest.mark.parametrize(
    "arr",
    [
        np.zeros((0, 5), dtype=np.int32),
        np.array([[True, False], [False, True]]),
        np.array([[np.nan, -0.0], [1e-310, np.inf]], dtype=np.float64),
        np.arange(12, dtype=">i4").reshape(3, 4).astype("<i4"),
    ],
    ids=["empty", "bool", "float-specials", "int"],
)
def test_any_array_round_trips(arr: np.ndarray) -> None:
    """Arrays that cannot be narrowed (empty, bool, float) keep dtype, shape and bytes."""
    m = msgs.GroundTruthMasks(1, 2, arr, arr)
    codec = msgs.codec_for(msgs.GroundTruthMasks)
    back = codec.decode(codec.encode(m))
    assert msgs.messages_equal(back, m)


def test_a_v1_log_message_still_decodes() -> None:
    """Bytes of the v1 schema (raw ``fslam.Array`` fields) decode through the v2 codec unchanged."""
    m = _masks(300, seed=4)
    v1 = msgs.codec_for(GtMasksV1).encode(GtMasksV1(m.frame, m.stamp_ns, m.instance, m.role))
    assert len(v1) > 480 * 640 * 5  # really the raw layout
    back = msgs.codec_for(msgs.GroundTruthMasks).decode(v1)
    assert msgs.messages_equal(back, m)


def test_corrupt_compressed_data_is_a_message_error() -> None:
    """Damaged compressed bytes fail with a MessageError, not a zstd traceback."""
    codec = msgs.codec_for(msgs.GroundTruthMasks)
    pb = codec.to_pb(_masks(83))
    pb.instance.data = pb.instance.data[:-7] + b"\x00" * 7
    with pytest.raises(msgs.MessageError, match="compact array"):
        codec.decode(pb.SerializeToString())


def test_ground_truth_masks_are_at_schema_version_2() -> None:
    """The layout change is versioned."""
    assert msgs.schema_version(msgs.GroundTruthMasks) == 2


@dataclass(frozen=True, eq=False)
class MaskV1:
    """The v1 wire layout of ``fslam.Mask``: raw packed bits in field 3."""

    height: int
    width: int
    bits: bytes


def _mask(seed: int = 0, h: int = 480, w: int = 640) -> msgs.Mask:
    return msgs.Mask.from_bool(_labels(np.random.default_rng(seed), h, w, 3) == 2)


def test_detection_masks_are_stored_compressed_and_decode_to_the_same_bits() -> None:
    """A full-resolution mask is a few hundred bytes in the log (not 38.4 kB) and decodes bit for bit."""
    m = _mask()
    codec = msgs.codec_for(msgs.Mask)
    pb = codec.to_pb(m)
    assert pb.bits == b"" and len(pb.bits_zstd) < 2_000
    back = codec.decode(codec.encode(m))
    assert back.bits == m.bits and (back.height, back.width) == (480, 640)
    assert np.array_equal(back.to_bool(), m.to_bool())


def test_a_v1_mask_with_raw_bits_still_decodes() -> None:
    """Mask bytes of the v1 layout (raw ``bits``) decode through the v2 codec unchanged."""
    m = _mask(seed=2, h=37, w=53)
    v1 = msgs.codec_for(MaskV1).encode(MaskV1(m.height, m.width, m.bits))
    back = msgs.codec_for(msgs.Mask).decode(v1)
    assert back.bits == m.bits and back.to_bool().shape == (37, 53)


def test_detection_sets_are_at_schema_version_2() -> None:
    """The mask layout change is versioned with the message that carries masks."""
    assert msgs.schema_version(msgs.DetectionSet) == 2


def test_corrupt_compressed_mask_bits_are_a_message_error() -> None:
    """Damaged ``bits_zstd`` fails with a MessageError naming the field."""
    codec = msgs.codec_for(msgs.Mask)
    pb = codec.to_pb(_mask())
    pb.bits_zstd = pb.bits_zstd[:6] + b"\xff" * 12
    with pytest.raises(msgs.MessageError, match=r"Mask\.bits"):
        codec.decode(pb.SerializeToString())


def test_compact_fields_must_name_array_or_bytes_fields() -> None:
    """Declaring a compact int field, or a missing field, is refused with the field named."""

    @dataclass(frozen=True, eq=False)
    class BadCompactInt:
        n: int
        compact_fields = ("n",)

    @dataclass(frozen=True, eq=False)
    class BadCompactName:
        n: int
        compact_fields = ("nope",)

    with pytest.raises(msgs.MessageError, match=r"BadCompactInt\.n"):
        msgs.codec_for(BadCompactInt)
    with pytest.raises(msgs.MessageError, match="nope"):
        msgs.codec_for(BadCompactName)
