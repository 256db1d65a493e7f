"""Synthetic sensor noise stored as noise-free images + generator state + residual: exact, compact, checked."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import zstandard

from fslam.msgs import GeneratorState, MessageError, NoiseRecipe, SensorNoise, codec_for
from fslam.msgs.noise import encode_noise, rebuild_noisy
from fslam.sources.synthetic import SyntheticSequence, preset

UNITS = 1000.0


@pytest.fixture(scope="module")
def rendered() -> tuple[np.ndarray, np.ndarray, NoiseRecipe]:
    """One frame of the tiny world: noisy RGB, noisy depth (mm) and the recipe the renderer exposes."""
    seq = SyntheticSequence(preset("tiny"))
    img = seq.frame(3).image
    depth = np.clip(np.round(img.depth_m * UNITS), 0, 65535).astype(np.uint16)
    gt = np.clip(np.round(img.depth_gt_m * UNITS), 0, 65535).astype(np.uint16)
    assert img.rgb_clean is not None and img.noise_state is not None
    r = seq.renderer.cfg
    recipe = NoiseRecipe(
        img.rgb_clean,
        np.where(depth > 0, gt, np.uint16(0)),
        GeneratorState.from_numpy(img.noise_state),
        r.rgb_noise_std,
        r.depth_noise_coeff,
    )
    return img.rgb, depth, recipe


def _roundtrip(noise: SensorNoise) -> SensorNoise:
    codec = codec_for(SensorNoise)
    return codec.decode(codec.encode(noise))


def test_noisy_pixels_rebuild_bit_for_bit(rendered: tuple[np.ndarray, np.ndarray, NoiseRecipe]) -> None:
    """The stored form (through its protobuf bytes) gives back the renderer's noisy RGB and depth exactly."""
    rgb, depth, recipe = rendered
    assert not np.array_equal(rgb, recipe.rgb_clean)  # the frame really is noisy
    noise = _roundtrip(encode_noise(3, 7, rgb, depth, recipe, UNITS))
    got_rgb, got_depth, got_recipe = rebuild_noisy(noise, recipe.rgb_clean, recipe.depth_clean, UNITS, "f3")
    assert got_rgb.dtype == np.uint8 and np.array_equal(got_rgb, rgb)
    assert got_depth is not None and got_depth.dtype == np.uint16 and np.array_equal(got_depth, depth)
    assert got_recipe.state == recipe.state
    assert not noise.rgb_fixes  # every miss is the one-level miss the flags code


def test_residual_is_far_smaller_than_the_noise(rendered: tuple[np.ndarray, np.ndarray, NoiseRecipe]) -> None:
    """The residual costs under a bit per sample; the noisy pixels compressed on their own cost several."""
    rgb, depth, recipe = rendered
    noise = encode_noise(3, 7, rgb, depth, recipe, UNITS)
    residual = len(noise.rgb_flags) + len(noise.rgb_fixes) + len(noise.depth_flags) + len(noise.depth_fixes)
    samples = rgb.size + depth.size
    assert residual * 8 / samples < 1.0
    # what the noise adds on top of the noise-free images when the noisy pixels are compressed instead
    z = zstandard.ZstdCompressor(level=19)
    extra = len(z.compress(rgb.tobytes() + depth.tobytes())) - len(
        z.compress(recipe.rgb_clean.tobytes() + recipe.depth_clean.tobytes())  # type: ignore[union-attr]
    )
    assert residual < extra / 3


def test_another_generator_state_fails_the_hash(rendered: tuple[np.ndarray, np.ndarray, NoiseRecipe]) -> None:
    """Noise drawn from another state (what a numpy that draws differently gives) is refused, not returned."""
    rgb, depth, recipe = rendered
    noise = encode_noise(3, 7, rgb, depth, recipe, UNITS)
    state = recipe.state
    other = dataclasses.replace(noise, state_hex=f"{state.state ^ 1:032x}")
    with pytest.raises(MessageError, match=r"frame 3: /sensor/rgb.*SHA-256"):
        rebuild_noisy(other, recipe.rgb_clean, recipe.depth_clean, UNITS, "frame 3: /sensor/rgb")


def test_damaged_residual_is_an_error(rendered: tuple[np.ndarray, np.ndarray, NoiseRecipe]) -> None:
    """A changed residual bit or truncated residual bytes are errors naming the place, never wrong pixels."""
    rgb, depth, recipe = rendered
    noise = encode_noise(3, 7, rgb, depth, recipe, UNITS)
    packed = bytearray(zstandard.ZstdDecompressor().decompress(noise.depth_flags))
    packed[len(packed) // 2] ^= 0x10
    flipped = dataclasses.replace(noise, depth_flags=zstandard.ZstdCompressor().compress(bytes(packed)))
    with pytest.raises(MessageError, match=r"frame 3.*depth pixels.*SHA-256"):
        rebuild_noisy(flipped, recipe.rgb_clean, recipe.depth_clean, UNITS, "frame 3")
    cut = dataclasses.replace(noise, rgb_flags=noise.rgb_flags[:-9])
    with pytest.raises(MessageError, match=r"frame 3: .*(damaged|expected)"):
        rebuild_noisy(cut, recipe.rgb_clean, recipe.depth_clean, UNITS, "frame 3")


def test_any_noise_free_image_is_exact_through_the_fixes(
    rendered: tuple[np.ndarray, np.ndarray, NoiseRecipe],
) -> None:
    """A poor prediction only costs bytes: the corrections make the rebuilt pixels exact all the same."""
    rgb, depth, recipe = rendered
    poor = dataclasses.replace(recipe, rgb_clean=np.full_like(recipe.rgb_clean, 128))
    noise = _roundtrip(encode_noise(0, 0, rgb, depth, poor, UNITS))
    assert noise.rgb_fixes
    got_rgb, got_depth, _ = rebuild_noisy(noise, poor.rgb_clean, poor.depth_clean, UNITS, "f0")
    assert np.array_equal(got_rgb, rgb) and np.array_equal(got_depth, depth)


def test_exact_recipe_has_an_empty_residual() -> None:
    """Images stored as they are (a frame without a recipe) need no generator and no residual."""
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    depth = rng.integers(0, 4000, (6, 5), dtype=np.uint16)
    noise = _roundtrip(encode_noise(1, 2, rgb, depth, NoiseRecipe.exact(rgb, depth), UNITS))
    assert noise.bit_generator == "" and not (noise.rgb_flags or noise.rgb_fixes or noise.depth_flags)
    got_rgb, got_depth, _ = rebuild_noisy(noise, rgb, depth, UNITS, "f1")
    assert np.array_equal(got_rgb, rgb) and np.array_equal(got_depth, depth)


def test_generator_state_round_trips_128_bits() -> None:
    """The PCG64 state survives the message (128-bit state and increment as hex) and redraws the same stream."""
    g = np.random.default_rng([9, 2, 5])
    g.random(3)
    state = GeneratorState.from_numpy(g.bit_generator.state)
    assert state.state >= 2**64 or state.inc >= 2**64  # the high halves matter
    rgb = np.zeros((2, 2, 3), dtype=np.uint8)
    noise = encode_noise(0, 0, rgb, None, NoiseRecipe(rgb, None, state, 1.0, 0.0), UNITS)
    back = _roundtrip(noise).generator_state()
    assert back == state
    assert np.array_equal(back.generator("x").random(4), g.random(4))
    with pytest.raises(MessageError, match="MT19937"):
        GeneratorState.from_numpy(np.random.Generator(np.random.MT19937(0)).bit_generator.state)


def test_invalid_generator_state_is_an_error() -> None:
    """A state PCG64 cannot take (out of range) is a MessageError naming the place, not a numpy error."""
    with pytest.raises(MessageError, match="frame 1: the noise generator state is invalid"):
        GeneratorState("PCG64", 2**140, 1).generator("frame 1")
    with pytest.raises(MessageError, match="frame 1: noise generator 'MT19937' is not supported"):
        GeneratorState("MT19937").generator("frame 1")
