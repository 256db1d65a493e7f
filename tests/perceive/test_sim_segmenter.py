"""The simulated SAM3-like segmenter: rates match the config, masks, determinism, calibration on presets."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.msgs import codec_for
from fslam.msgs.base import CameraIntrinsics, Role
from fslam.msgs.perceive import DetectionSet, EdgeType, RelationStatus
from fslam.perceive.relations2d import PromptSet, Rules2DConfig, mask_box
from fslam.perceive.sim_errors import SimPerceptionError
from fslam.perceive.sim_segmenter import SimDetections, SimSegmenter, SimSegmenterConfig, box_view_stats
from fslam.perceive.sim_tagger import SYNONYMS, canonical_tag, label_names
from fslam.sources.synthetic import Scene, SyntheticSequence, preset
from tests.perceive.helpers import prompts_from_scene


@dataclass(frozen=True, eq=False)
class World:
    """A preset's scene, camera, oracle prompts and a few rendered instance masks with poses."""

    scene: Scene
    camera: CameraIntrinsics
    prompts: PromptSet
    frames: tuple[tuple[int, np.ndarray, np.ndarray], ...]

    def run(self, cfg: SimSegmenterConfig | None = None, seed: int = 0) -> Iterator[SimDetections]:
        """Segment every frame with a generator seeded by (seed, frame)."""
        seg = SimSegmenter(cfg)
        for i, inst, T in self.frames:
            yield seg.segment(
                inst,
                self.scene.nodes,
                self.camera,
                T,
                self.prompts,
                np.random.default_rng([seed, i]),
                frame=i,
            )


def make_world(name: str, width: int, n_frames: int) -> World:
    """Render ``n_frames`` frames spread over a preset's trajectory (geometry only) at ``width`` pixels."""
    cfg = preset(name)
    cfg = dataclasses.replace(cfg, render=dataclasses.replace(cfg.render, width=width, height=width * 3 // 4))
    seq = SyntheticSequence(cfg)
    idx = np.linspace(0, len(seq) - 1, n_frames).astype(int)
    frames = []
    for i in idx:
        T = seq.trajectory[int(i)][1]
        _, inst = seq.renderer.geometry(T)
        frames.append((int(i), inst, T))
    return World(seq.scene, seq.camera, prompts_from_scene(seq.scene), tuple(frames))


@pytest.fixture(scope="module")
def kitchen_small() -> World:
    """The kitchen at 160×120, 60 frames: enough node-views for rate tests."""
    return make_world("kitchen", 160, 60)


def binomial_ok(k: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    """``k`` successes in ``n`` trials are within ``sigmas`` standard deviations of ``n·p``."""
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


def ancestors(scene: Scene, node_id: int) -> set[int]:
    """Ancestor node ids of a node."""
    out = set()
    p = scene.node(node_id).parent_id
    while p is not None:
        out.add(p)
        p = scene.node(p).parent_id
    return out


QUIET = SimSegmenterConfig(
    mask_noise_prob=0.0, mask_jitter_max_px=0, bleed_prob=0.0, swap_prob=0.0, fp_prob=0.0, confusion_prob=0.0
)


# -- rates -----------------------------------------------------------------------------------------


def test_base_miss_rate_matches_the_config(kitchen_small: World) -> None:
    """With the logistic term off every node-view has p_miss = miss_base, and the misses follow it."""
    cfg = SimSegmenterConfig(miss_base=0.3, miss_scale=0.0)
    views = [v for out in kitchen_small.run(cfg) for v in out.views]
    assert len(views) > 800
    assert all(v.p_miss == pytest.approx(0.3) for v in views)
    assert binomial_ok(sum(v.missed for v in views), len(views), 0.3)


def test_logistic_misses_follow_size_truncation_and_occlusion(kitchen_small: World) -> None:
    """With defaults the misses match the modelled probabilities; small and truncated views miss more."""
    views = [v for out in kitchen_small.run() for v in out.views]
    k = sum(v.missed for v in views)
    assert (
        abs(k - sum(v.p_miss for v in views))
        <= 4 * math.sqrt(sum(v.p_miss * (1 - v.p_miss) for v in views)) + 1
    )
    ref_px = SimSegmenterConfig().miss_area_ref_frac * 160 * 120
    small = [v for v in views if v.area_px < 1.5 * ref_px]
    large = [v for v in views if v.area_px > 10 * ref_px and v.truncation < 0.1 and v.occlusion < 0.5]
    cut = [v for v in views if v.truncation > 0.5]
    assert len(small) > 50 and len(large) > 50 and len(cut) > 30
    rate = {
        name: sum(v.missed for v in vs) / len(vs)
        for name, vs in (("small", small), ("large", large), ("cut", cut))
    }
    assert rate["small"] > 0.4 > 0.1 > rate["large"]
    assert rate["cut"] > 2 * rate["large"]
    cfg = SimSegmenterConfig()
    assert cfg.miss_probability(1e-4, 0.0, 0.0) > cfg.miss_probability(4e-3, 0.0, 0.0)
    assert cfg.miss_probability(4e-3, 0.6, 0.0) > cfg.miss_probability(4e-3, 0.0, 0.0)
    assert cfg.miss_probability(4e-3, 0.0, 0.8) > cfg.miss_probability(4e-3, 0.0, 0.0)


def test_identity_swap_rate_matches_the_config(kitchen_small: World) -> None:
    """Eligible units take a nearby same-label unit of another parent at swap_prob."""
    cfg = dataclasses.replace(QUIET, swap_prob=0.4)
    cands = [
        c
        for out in kitchen_small.run(cfg)
        for c in out.candidates
        if c.role is Role.U and not c.false_positive
    ]
    eligible = [c for c in cands if c.swap_eligible]
    assert len(eligible) > 150
    assert binomial_ok(sum(c.swapped for c in eligible), len(eligible), 0.4)
    assert not any(c.swapped for c in cands if not c.swap_eligible)
    scene = kitchen_small.scene
    for c in eligible:
        if c.swapped:
            a, b = scene.node(c.node_id), scene.node(c.pixel_node)
            assert a.label == b.label and a.parent_id != b.parent_id


def test_swapped_detection_carries_the_partner_pixels(kitchen_small: World) -> None:
    """Without mask noise a swapped unit's mask is exactly its partner's pixels; source_node names the partner."""
    cfg = dataclasses.replace(QUIET, swap_prob=1.0)
    found = 0
    for (_, inst, _), out in zip(kitchen_small.frames, kitchen_small.run(cfg), strict=True):
        for d, src, t in zip(out.detections.detections, out.source_node, out.truth, strict=True):
            if t.swapped:
                found += 1
                assert src == t.pixel_node != t.node_id
                assert np.array_equal(d.mask.to_bool(), inst == src)
    assert found > 20


def test_synonym_rate_matches_the_config(kitchen_small: World) -> None:
    """raw_label is a synonym of the label at synonym_prob; the label stays the prompt text."""
    cfg = dataclasses.replace(QUIET, synonym_prob=0.5)
    cands = [c for out in kitchen_small.run(cfg) for c in out.candidates if c.synonym_eligible]
    assert len(cands) > 500
    assert binomial_ok(sum(c.synonym for c in cands), len(cands), 0.5)
    for out in kitchen_small.run(cfg):
        for d, t in zip(out.detections.detections, out.truth, strict=True):
            assert d.label == t.prompt
            assert (d.raw_label != d.label) == t.synonym
            if t.synonym:
                assert d.raw_label in SYNONYMS[canonical_tag(d.label)]


def test_false_positive_rate_matches_the_config(kitchen_small: World) -> None:
    """Each prompt run yields a background blob at fp_prob."""
    cfg = dataclasses.replace(QUIET, fp_prob=0.3)
    runs = fps = 0
    for out in kitchen_small.run(cfg):
        runs += len(out.prompts_run)
        fps += sum(c.false_positive for c in out.candidates)
        assert all(c.node_id == 0 == c.pixel_node for c in out.candidates if c.false_positive)
    assert runs > 500
    assert binomial_ok(fps, runs, 0.3)


def test_confusion_rate_matches_the_config(kitchen_small: World) -> None:
    """A detected node with a confusable prompt of its role (door ↔ drawer) answers it at confusion_prob."""
    cfg = dataclasses.replace(QUIET, confusion_prob=0.4)
    cands = [
        c
        for out in kitchen_small.run(cfg)
        for c in out.candidates
        if c.stage == 1 and not c.false_positive and c.confusion_eligible
    ]
    assert len(cands) > 200
    assert binomial_ok(sum(c.confused for c in cands), len(cands), 0.4)
    scene = kitchen_small.scene
    for c in cands:
        assert (c.prompt not in label_names(scene.node(c.node_id).label)) == c.confused


# -- masks and boxes -------------------------------------------------------------------------------


def test_masks_are_the_node_and_its_descendants_without_noise(kitchen_small: World) -> None:
    """Noise off: each mask is exactly the instance pixels of its node's subtree; parents contain children."""
    scene = kitchen_small.scene
    parents_checked = 0
    for (_, inst, _), out in zip(kitchen_small.frames, kitchen_small.run(QUIET), strict=True):
        ds = out.detections
        masks = [d.mask.to_bool() for d in ds.detections]
        for d, m, src in zip(ds.detections, masks, out.source_node, strict=True):
            subtree = {src} | {n.node_id for n in scene.nodes if src in ancestors(scene, n.node_id)}
            assert np.array_equal(m, np.isin(inst, list(subtree)))
            assert (d.mask.height, d.mask.width) == (ds.image_height, ds.image_width)
        for h in ds.relations:
            c_src, p_src = out.source_node[h.child_det], out.source_node[h.parent_det]
            if p_src in ancestors(scene, c_src):
                assert not (masks[h.child_det] & ~masks[h.parent_det]).any()
                parents_checked += 1
    assert parents_checked > 100


def test_noisy_parent_masks_still_cover_their_childrens_pixels(kitchen_small: World) -> None:
    """With default noise a parent's mask still holds every visible pixel of its descendants."""
    scene = kitchen_small.scene
    checked = 0
    for (_, inst, _), out in zip(kitchen_small.frames, kitchen_small.run(), strict=True):
        for d, src in zip(out.detections.detections, out.source_node, strict=True):
            kids = [n.node_id for n in scene.nodes if src and src in ancestors(scene, n.node_id)]
            if kids and np.isin(inst, kids).any():
                assert not (np.isin(inst, kids) & ~d.mask.to_bool()).any()
                checked += 1
    assert checked > 100


def test_boxes_are_the_mask_boxes_and_masks_are_lossless(kitchen_small: World) -> None:
    """Every box is the inclusive bounding box of its full-resolution, bit-packed mask."""
    n = 0
    for out in kitchen_small.run():
        for d in out.detections.detections:
            m = d.mask.to_bool()
            assert m.shape == (120, 160)
            assert mask_box(m) == d.box_xyxy
            assert d.mask.area() == int(m.sum()) > 0
            n += 1
    assert n > 200


# -- structure -------------------------------------------------------------------------------------


def test_same_seed_same_bytes_other_seed_other_bytes(kitchen_small: World) -> None:
    """The DetectionSet encodes to identical bytes for the same seed and differs for another."""
    codec = codec_for(DetectionSet)
    a = [codec.encode(o.detections) for o in kitchen_small.run(seed=3)]
    b = [codec.encode(o.detections) for o in kitchen_small.run(seed=3)]
    c = [codec.encode(o.detections) for o in kitchen_small.run(seed=4)]
    assert a == b
    assert sum(x != y for x, y in zip(a, c, strict=True)) > len(a) // 2


def test_relation_hints_are_consistent_with_the_rules(kitchen_small: World) -> None:
    """Hints refer to real detections, carry one status per child and type, and ambiguous means unselected."""
    statuses = set()
    units = contained = remote = standalone = 0
    for out in kitchen_small.run():
        ds = out.detections
        for r in ds.remote:
            a, b = ds.detections[r.from_det], ds.detections[r.to_det]
            assert (a.label, b.label, r.from_label, r.to_label) == (
                r.from_label,
                r.to_label,
                a.label,
                b.label,
            )
            assert r.evidence == min(a.score, b.score)
            assert a.score == max(d.score for d in ds.detections if d.label == a.label)
            remote += 1
        n = len(ds.detections)
        assert len(out.source_node) == len(out.truth) == n
        assert [d.det_id for d in ds.detections] == list(range(n))
        roles = dict(kitchen_small.prompts.prompts)
        assert all(roles[d.label] is d.role for d in ds.detections)
        groups: dict[tuple[int, EdgeType], list] = {}
        for h in ds.relations:
            assert 0 <= h.child_det < n and 0 <= h.parent_det < n
            groups.setdefault((h.child_det, h.edge_type), []).append(h)
        for hs in groups.values():
            assert len({h.status for h in hs}) == 1
            assert sum(h.selected for h in hs) <= 1
            if hs[0].status in (RelationStatus.AMBIGUOUS, RelationStatus.NONE):
                assert not any(h.selected for h in hs)
            statuses.add(hs[0].status)
        for d in ds.detections:  # r1 ran on every unit (a later rule may still remove its parent)
            if d.role is Role.U and not kitchen_small.prompts.allowed_parents(d.label, d.role):
                # a standalone unit (switch, outlet): r1 keeps it as a remote endpoint, it has no parent
                assert d.label in kitchen_small.prompts.remote_endpoints()
                standalone += 1
            elif d.role is Role.U:
                units += 1
                contained += any(h.child_det == d.det_id and h.contain >= 0.9 for h in ds.relations)
    assert {RelationStatus.CONFIRMED, RelationStatus.CONFIRMED_MASK} <= statuses
    assert contained >= 0.9 * units > 50
    assert remote > 5 and standalone > 5


def test_stage_two_prompts_only_the_units_of_surviving_parents(kitchen_small: World) -> None:
    """If no drawer survives stage 1, handles are not prompted; otherwise they are."""
    prompts = PromptSet.from_present(
        [
            {
                "object": "cabinet",
                "functional_carriers": [{"carrier": "drawer", "interactive_units": [{"unit": "handle"}]}],
            }
        ],
        hint_only=("cabinet",),
    )
    prompts = PromptSet(
        prompts=(("drawer", Role.C), ("handle", Role.U)),
        u_to_allowed_parents=prompts.u_to_allowed_parents,
        c_to_allowed_parents={},
    )
    seg = SimSegmenter(QUIET, rules=Rules2DConfig(score_thr_c=1.0))  # no C survives
    _, inst, T = kitchen_small.frames[10]
    out = seg.segment(
        inst, kitchen_small.scene.nodes, kitchen_small.camera, T, prompts, np.random.default_rng(0)
    )
    assert out.prompts_run == ("drawer",)
    assert not any(v.prompt_run for v in out.views if v.prompt == "handle")
    assert out.detections.detections == ()
    ran = [
        SimSegmenter(QUIET).segment(
            inst, kitchen_small.scene.nodes, kitchen_small.camera, T, prompts, np.random.default_rng(s)
        )
        for s in range(3)
    ]
    assert any(o.prompts_run == ("drawer", "handle") for o in ran)


def test_box_view_stats_truncation_and_occlusion() -> None:
    """A flat 1×1 m panel 2 m ahead: fully in view → no truncation; half off the image → 0.5."""
    cam = CameraIntrinsics(200, 200, 100.0, 100.0, 99.5, 99.5)
    T = np.eye(4)
    trunc, occ = box_view_stats((-0.5, -0.5, 2.0), (0.5, 0.5, 2.001), T, cam, visible_px=2500)
    assert trunc == pytest.approx(0.0, abs=0.02) and occ == pytest.approx(0.0, abs=0.05)
    trunc, occ = box_view_stats((-0.5, -0.5, 2.0), (0.5, 0.5, 2.001), T, cam, visible_px=1250)
    assert occ == pytest.approx(0.5, abs=0.05)
    trunc, _ = box_view_stats((-0.5 + 4.0, -0.5, 2.0), (0.5 + 4.0, 0.5, 2.001), T, cam, visible_px=0)
    assert trunc == 1.0
    # a panel 2 m to the right at 4 m: its projection spans u = 125..175 … fully inside
    # and one whose centre sits on the image's right edge is half outside
    trunc, _ = box_view_stats((3.5 - 0.5, -0.5, 3.5), (3.5 + 0.5, 0.5, 3.501), T, cam, visible_px=0)
    assert 0.4 < trunc < 0.6
    trunc, occ = box_view_stats((-1, -1, -3), (1, 1, -2), T, cam, visible_px=0)
    assert (trunc, occ) == (1.0, 1.0)  # behind the camera


# -- calibration on the presets --------------------------------------------------------------------


@pytest.mark.parametrize("name", ["kitchen", "repetitive"])
def test_defaults_give_ambiguity_handle_confusion_and_distant_misses(name: str) -> None:
    """Defaults make single-frame ambiguity and handle confusion occur, neither rare nor constant.

    Bands: ambiguous units 3–30 % of the surviving units, identity-swapped units 2–25 %, and handles
    beyond 2 m missed at least 15 % of the time by the model, clearly more than within 1.5 m.
    """
    world = make_world(name, 320, 40)
    units = ambiguous = swapped = 0
    near, far = [], []
    for out in world.run():
        ds = out.detections
        amb = {h.child_det for h in ds.relations if h.status is RelationStatus.AMBIGUOUS}
        for d, t in zip(ds.detections, out.truth, strict=True):
            if d.role is Role.U:
                units += 1
                ambiguous += d.det_id in amb
                swapped += t.swapped
        for v in out.views:
            if v.label == "handle" and v.prompt_run:
                (near if v.distance_m < 1.5 else far if v.distance_m >= 2.0 else []).append(v.p_miss)
    assert units > 100
    assert 0.03 <= ambiguous / units <= 0.30
    assert 0.02 <= swapped / units <= 0.25
    assert len(far) > 10 and len(near) > 10
    assert np.mean(far) >= 0.15 and np.mean(far) > 1.5 * np.mean(near)


# -- errors ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"miss_base": 1.5}, "miss_base"),
        ({"swap_prob": -0.1}, "swap_prob"),
        ({"score_noise_std": -1.0}, "score_noise_std"),
        ({"mask_noise_max_px": -2}, "mask_noise_max_px"),
        ({"fp_area_u": (0.1, 0.01)}, "fp_area_u"),
        ({"confusable": (("handle", "handle"),)}, "confusable"),
        ({"fp_score_min": 0.9, "fp_score_max": 0.5}, "fp_score_max"),
    ],
)
def test_bad_config_names_the_key(changes: dict[str, object], key: str) -> None:
    """Negative noise or probabilities above 1 raise ConfigError naming the key."""
    with pytest.raises(ConfigError, match=key):
        SimSegmenterConfig(**changes)  # type: ignore[arg-type]


def test_bad_inputs_are_named(kitchen_small: World) -> None:
    """A mask of the wrong size is a SimPerceptionError naming both sizes."""
    _, inst, T = kitchen_small.frames[0]
    with pytest.raises(SimPerceptionError, match="60, 80"):
        SimSegmenter().segment(
            inst[::2, ::2],
            kitchen_small.scene.nodes,
            kitchen_small.camera,
            T,
            kitchen_small.prompts,
            np.random.default_rng(0),
        )
