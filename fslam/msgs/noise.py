"""Synthetic sensor noise stored exactly: the noise-free images, the noise generator's state and a residual.

A synthetic frame's noisy pixels cost about 0.65 MB per 640×480 frame to store losslessly (the noise
does not compress), but they are a deterministic function of the noise-free render and the state of
the generator that drew the noise. So such a frame is stored as its noise-free images (lossless
WebP / 16-bit PNG on ``/sensor/rgb`` and ``/sensor/depth``) plus a :class:`SensorNoise` message on
``/sensor/noise``: the generator state, the noise parameters, a *residual* and the SHA-256 of the noisy
pixels. Decoding draws the same noise, predicts the noisy pixels from the noise-free ones, corrects
the prediction with the residual and checks the hash, so the frame decodes bit for bit or fails.

The stored noise-free RGB is the render rounded to 8 bits, so the prediction
``rint(clean + noise)`` misses the recorded value by one level where the render's fraction and the
noise's fraction straddle a rounding boundary (about a quarter of the samples). The decoder knows
which way such a miss can go (the sign of the prediction's own rounding fraction ``f``) and how likely
it is (about ``|f|``), so the residual is one bit per sample, "missed by one level towards ``f``",
grouped by ``|f|`` into :data:`BUCKETS` runs so that zstd codes each run near its entropy (about
0.75 bits per sample). Samples the prediction misses otherwise (e.g. a generator or numpy whose
draws differ) are listed explicitly (``*_fixes``). Depth works the same way in its integer units, with
the axial noise ``sigma = depth_noise_coeff * z**2``; pixels without sensor depth are 0 in the
noise-free depth image, so its PNG also carries the sensor's dropout.

The residual makes any prediction exact, so the hash is what detects a numpy whose generator
does not reproduce the recorded noise (the residual then no longer matches the prediction).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.msgs.base import Value, message
from fslam.msgs.errors import MessageError

__all__ = ["BUCKETS", "GeneratorState", "NoiseRecipe", "SensorNoise", "encode_noise", "rebuild_noisy"]

#: Runs the residual bits are grouped into, by the prediction's rounding fraction ``|f|`` in [0, 0.5].
BUCKETS = 16
_ZSTD_LEVEL = 3
_PCG64 = "PCG64"


@dataclass(frozen=True)
class GeneratorState:
    """The state of a numpy PCG64 bit generator (``Generator.bit_generator.state``), or no generator.

    Attributes:
        bit_generator: ``"PCG64"``, or ``""`` when no noise was drawn.
        state: The 128-bit LCG state.
        inc: The 128-bit increment.
        has_uint32: Whether a 32-bit half of the last 64-bit output is buffered (0 or 1).
        uinteger: That buffered half.
    """

    bit_generator: str = ""
    state: int = 0
    inc: int = 0
    has_uint32: int = 0
    uinteger: int = 0

    @staticmethod
    def from_numpy(state: dict[str, Any]) -> GeneratorState:
        """From ``Generator.bit_generator.state`` (a PCG64 one)."""
        name = state.get("bit_generator")
        if name != _PCG64:
            raise MessageError(f"noise generator {name!r} is not supported (only {_PCG64})")
        inner = state["state"]
        return GeneratorState(
            _PCG64, int(inner["state"]), int(inner["inc"]), int(state["has_uint32"]), int(state["uinteger"])
        )

    def generator(self, where: str) -> np.random.Generator:
        """A numpy generator in this state."""
        if self.bit_generator != _PCG64:
            raise MessageError(f"{where}: noise generator {self.bit_generator!r} is not supported")
        bg = np.random.PCG64()
        try:
            bg.state = {
                "bit_generator": _PCG64,
                "state": {"state": self.state, "inc": self.inc},
                "has_uint32": self.has_uint32,
                "uinteger": self.uinteger,
            }
        except (ValueError, TypeError, OverflowError) as exc:
            raise MessageError(f"{where}: the noise generator state is invalid ({exc})") from None
        return np.random.Generator(bg)


@dataclass(frozen=True, eq=False)
class NoiseRecipe:
    """How a synthetic frame's noisy pixels were made from its noise-free ones (see the module docs).

    Attributes:
        rgb_clean: H×W×3 uint8, the noise-free image rounded to 8 bits.
        depth_clean: H×W uint16 noise-free depth in the frame's depth units where the sensor reported
            depth and 0 where it did not, or None for a frame without depth.
        state: The generator state before the noise draws: ``standard_normal((H, W, 3), float32)``
            scaled by ``rgb_noise_std`` (when > 0), then ``standard_normal((H, W), float32)`` for the
            depth (when ``depth_noise_coeff`` > 0).
        rgb_noise_std: Standard deviation of the RGB noise in 8-bit levels (0 = none).
        depth_noise_coeff: Axial depth noise ``sigma(z) = coeff * z**2`` (1/m; 0 = none).
    """

    rgb_clean: np.ndarray
    depth_clean: np.ndarray | None
    state: GeneratorState
    rgb_noise_std: float
    depth_noise_coeff: float

    @staticmethod
    def exact(rgb: np.ndarray, depth: np.ndarray | None) -> NoiseRecipe:
        """The recipe of images stored as they are (no noise: the residual is empty)."""
        return NoiseRecipe(rgb, depth, GeneratorState(), 0.0, 0.0)


@message(version=1)
@dataclass(frozen=True, eq=False)
class SensorNoise(Value):
    """The noise of a synthetic frame (on ``/sensor/noise``; the noise-free images are on ``/sensor/rgb`` / ``/sensor/depth``).

    Attributes:
        bit_generator: ``"PCG64"``, or empty when no noise was drawn.
        state_hex: The generator's 128-bit state, 32 hex digits.
        inc_hex: Its 128-bit increment, 32 hex digits.
        has_uint32: The generator's buffered-half flag.
        uinteger: The buffered half.
        rgb_noise_std: RGB noise standard deviation (8-bit levels).
        depth_noise_coeff: Axial depth noise coefficient (1/m).
        rgb_sha256: SHA-256 hex of the noisy RGB pixels (H×W×3 uint8, C order).
        rgb_flags: zstd of the packed residual bits, grouped by bucket.
        rgb_fixes: zstd of the other corrections (``<u4`` flat indices, then ``<i4`` residuals), or empty.
        depth_sha256: SHA-256 hex of the noisy depth (H×W ``<u2``), empty without depth.
        depth_flags: As ``rgb_flags``, for the depth.
        depth_fixes: As ``rgb_fixes``, for the depth.
    """

    frame: int
    stamp_ns: int
    bit_generator: str
    state_hex: str
    inc_hex: str
    has_uint32: int
    uinteger: int
    rgb_noise_std: float
    depth_noise_coeff: float
    rgb_sha256: str
    rgb_flags: bytes
    rgb_fixes: bytes
    depth_sha256: str
    depth_flags: bytes
    depth_fixes: bytes

    def generator_state(self) -> GeneratorState:
        """The generator state this message records."""
        if not self.bit_generator:
            return GeneratorState()
        try:
            return GeneratorState(
                self.bit_generator,
                int(self.state_hex, 16),
                int(self.inc_hex, 16),
                self.has_uint32,
                self.uinteger,
            )
        except ValueError:
            raise MessageError(
                f"frame {self.frame}: /sensor/noise holds a malformed generator state"
            ) from None


def _sha256(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _draws(
    state: GeneratorState,
    rgb_std: float,
    depth_coeff: float,
    rgb_shape: tuple[int, ...],
    with_depth: bool,
    where: str,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The RGB noise (scaled) and the unit depth noise, drawn in the renderer's order."""
    if rgb_std <= 0 and depth_coeff <= 0:
        return None, None
    g = state.generator(where)
    n_rgb = g.standard_normal(rgb_shape, dtype=np.float32) * np.float32(rgb_std) if rgb_std > 0 else None
    n_depth = g.standard_normal(rgb_shape[:2], dtype=np.float32) if depth_coeff > 0 and with_depth else None
    return n_rgb, n_depth


def _predict_rgb(clean: np.ndarray, n: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Predicted noisy RGB (int32) and the prediction's rounding fraction (float32, in [-0.5, 0.5])."""
    if n is None:
        return clean.astype(np.int32), np.zeros(clean.shape, dtype=np.float32)
    x = clean.astype(np.float32) + n
    r = np.rint(x)
    return np.clip(r, 0, 255).astype(np.int32), x - r


def _predict_depth(
    clean: np.ndarray, n: np.ndarray | None, coeff: float, units_per_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted noisy depth (int32; 0 where the clean depth is 0) and its rounding fraction."""
    valid = clean > 0
    if n is None:
        return clean.astype(np.int32), np.zeros(clean.shape, dtype=np.float32)
    z = clean.astype(np.float32)
    x = z + n * (np.float32(coeff / units_per_m) * z * z)
    r = np.rint(x)
    pred = np.where(valid, np.clip(r, 1, 65535), 0).astype(np.int32)
    return pred, np.where(valid, x - r, np.float32(0.0)).astype(np.float32)


def _order(frac: np.ndarray) -> np.ndarray:
    bucket = np.minimum((np.abs(frac.ravel()) * np.float32(2 * BUCKETS)).astype(np.uint8), BUCKETS - 1)
    return np.argsort(bucket, kind="stable")


def _encode_residual(actual: np.ndarray, pred: np.ndarray, frac: np.ndarray) -> tuple[bytes, bytes]:
    import zstandard

    r = actual.astype(np.int32).ravel() - pred.ravel()
    if not r.any():
        return b"", b""
    neg = frac.ravel() < 0
    towards = np.where(neg, -r, r)  # +1: missed by one level in the direction of the fraction
    ones = towards == 1
    fix = np.flatnonzero((towards != 0) & ~ones)
    z = zstandard.ZstdCompressor(level=_ZSTD_LEVEL)
    flags = z.compress(np.packbits(ones[_order(frac)]).tobytes()) if ones.any() else b""
    fixes = b""
    if fix.size:
        fixes = z.compress(fix.astype("<u4").tobytes() + r[fix].astype("<i4").tobytes())
    return flags, fixes


def _unzstd(data: bytes, limit: int, where: str) -> bytes:
    import zstandard

    try:
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=limit)
    except zstandard.ZstdError as exc:
        raise MessageError(f"{where}: the noise residual is damaged ({exc})") from None


def _decode_residual(
    pred: np.ndarray, frac: np.ndarray, flags: bytes, fixes: bytes, where: str
) -> np.ndarray:
    n = pred.size
    out = pred.ravel().copy()
    if flags:
        packed = np.frombuffer(_unzstd(flags, (n + 7) // 8, where), dtype=np.uint8)
        if packed.size != (n + 7) // 8:
            raise MessageError(
                f"{where}: the noise residual has {packed.size} bytes, {(n + 7) // 8} expected"
            )
        t = np.empty(n, dtype=np.int8)
        t[_order(frac)] = np.unpackbits(packed, count=n).view(np.int8)
        np.negative(t, out=t, where=frac.ravel() < 0)
        out += t
    if fixes:
        raw = _unzstd(fixes, 8 * n, where)
        k = len(raw) // 8
        if len(raw) != 8 * k:
            raise MessageError(f"{where}: the noise corrections have {len(raw)} bytes, not a multiple of 8")
        idx = np.frombuffer(raw[: 4 * k], dtype="<u4").astype(np.int64)
        if k and int(idx.max()) >= n:
            raise MessageError(f"{where}: a noise correction points outside the image")
        out[idx] = pred.ravel()[idx] + np.frombuffer(raw[4 * k :], dtype="<i4")
    return out


def encode_noise(
    frame: int,
    stamp_ns: int,
    rgb: np.ndarray,
    depth: np.ndarray | None,
    recipe: NoiseRecipe,
    depth_units_per_m: float,
) -> SensorNoise:
    """The :class:`SensorNoise` that rebuilds ``rgb`` / ``depth`` (the noisy pixels) from ``recipe``."""
    where = f"frame {frame}"
    if recipe.rgb_clean.shape != rgb.shape or recipe.rgb_clean.dtype != np.uint8:
        raise MessageError(
            f"{where}: the noise-free RGB is {recipe.rgb_clean.dtype} {recipe.rgb_clean.shape}, the frame {rgb.shape}"
        )
    if (depth is None) != (recipe.depth_clean is None) or (
        depth is not None
        and recipe.depth_clean is not None
        and (recipe.depth_clean.shape != depth.shape or recipe.depth_clean.dtype != np.uint16)
    ):
        raise MessageError(f"{where}: the noise-free depth does not match the frame's depth")
    n_rgb, n_depth = _draws(
        recipe.state, recipe.rgb_noise_std, recipe.depth_noise_coeff, rgb.shape, depth is not None, where
    )
    rgb_flags, rgb_fixes = _encode_residual(rgb, *_predict_rgb(recipe.rgb_clean, n_rgb))
    depth_flags = depth_fixes = b""
    if depth is not None and recipe.depth_clean is not None:
        pred, frac = _predict_depth(recipe.depth_clean, n_depth, recipe.depth_noise_coeff, depth_units_per_m)
        depth_flags, depth_fixes = _encode_residual(depth, pred, frac)
    s = recipe.state
    return SensorNoise(
        frame=frame,
        stamp_ns=stamp_ns,
        bit_generator=s.bit_generator,
        state_hex=f"{s.state:032x}" if s.bit_generator else "",
        inc_hex=f"{s.inc:032x}" if s.bit_generator else "",
        has_uint32=s.has_uint32,
        uinteger=s.uinteger,
        rgb_noise_std=float(recipe.rgb_noise_std),
        depth_noise_coeff=float(recipe.depth_noise_coeff),
        rgb_sha256=_sha256(rgb),
        rgb_flags=rgb_flags,
        rgb_fixes=rgb_fixes,
        depth_sha256="" if depth is None else _sha256(depth.astype("<u2")),
        depth_flags=depth_flags,
        depth_fixes=depth_fixes,
    )


def rebuild_noisy(
    noise: SensorNoise,
    rgb_clean: np.ndarray,
    depth_clean: np.ndarray | None,
    depth_units_per_m: float,
    where: str,
) -> tuple[np.ndarray, np.ndarray | None, NoiseRecipe]:
    """The noisy RGB and depth of a frame, checked against their hashes, and the recipe that made them.

    Raises:
        MessageError: The rebuilt pixels do not match the recorded hash (this numpy does not draw the
            recorded noise, or the data is damaged), or the residual is malformed. ``where`` names
            the frame and channel.
    """
    if rgb_clean.ndim != 3 or rgb_clean.shape[2] != 3 or rgb_clean.dtype != np.uint8:
        raise MessageError(
            f"{where}: the noise-free RGB is {rgb_clean.dtype} {rgb_clean.shape}, not H×W×3 uint8"
        )
    if depth_clean is not None and (
        depth_clean.shape != rgb_clean.shape[:2] or depth_clean.dtype != np.uint16
    ):
        raise MessageError(f"{where}: the noise-free depth is {depth_clean.dtype} {depth_clean.shape}")
    state = noise.generator_state()
    n_rgb, n_depth = _draws(
        state, noise.rgb_noise_std, noise.depth_noise_coeff, rgb_clean.shape, depth_clean is not None, where
    )
    flat = _decode_residual(*_predict_rgb(rgb_clean, n_rgb), noise.rgb_flags, noise.rgb_fixes, where)
    if flat.min(initial=0) < 0 or flat.max(initial=0) > 255:
        raise MessageError(f"{where}: the rebuilt RGB leaves the 8-bit range (the noise residual is damaged)")
    rgb = flat.astype(np.uint8).reshape(rgb_clean.shape)
    _check(rgb, noise.rgb_sha256, where, "RGB")
    depth = None
    if depth_clean is not None:
        pred, frac = _predict_depth(depth_clean, n_depth, noise.depth_noise_coeff, depth_units_per_m)
        flat = _decode_residual(pred, frac, noise.depth_flags, noise.depth_fixes, where)
        if flat.min(initial=0) < 0 or flat.max(initial=0) > 65535:
            raise MessageError(
                f"{where}: the rebuilt depth leaves the 16-bit range (the noise residual is damaged)"
            )
        depth = flat.astype(np.uint16).reshape(depth_clean.shape)
        _check(depth.astype("<u2"), noise.depth_sha256, where, "depth")
    recipe = NoiseRecipe(rgb_clean, depth_clean, state, noise.rgb_noise_std, noise.depth_noise_coeff)
    return rgb, depth, recipe


def _check(a: np.ndarray, expected: str, where: str, what: str) -> None:
    if _sha256(a) != expected:
        raise MessageError(
            f"{where}: the {what} pixels rebuilt from the noise-free image and /sensor/noise do not match "
            f"the recorded SHA-256 (numpy {np.__version__} does not reproduce the recorded "
            f"{'noise' if expected else 'image'}, or the log is damaged)"
        )
