"""The dense synthetic preset is dense for the mapper: many ground-truth nodes, many detections per frame."""

from __future__ import annotations

from collections import Counter

import numpy as np

from fslam.msgs.base import Role
from fslam.sources.synthetic import SyntheticSequence, preset
from tests.perceive.helpers import perceive_frames

#: Every k-th frame of the 300 is perceived (30 frames spread over the whole path, ~5 s).
STRIDE = 10


def test_dense_preset_has_many_nodes_and_detections_per_frame() -> None:
    """≥ 300 GT nodes; ≥ 40 detections per frame on average after the segmenter's rules."""
    seq = SyntheticSequence(preset("dense"))
    assert (seq.camera.width, seq.camera.height, len(seq)) == (320, 240, 300)
    roles = Counter(n.role for n in seq.scene.nodes)
    assert len(seq.scene.nodes) >= 300 and roles[Role.U] > roles[Role.C] > roles[Role.O]
    poses = [(i, seq.trajectory[i][1]) for i in range(0, len(seq), STRIDE)]
    out = perceive_frames(seq, poses)
    counts = [len(sim.detections.detections) for *_, sim in out]
    assert out[-1][2].scene_locked and out[-1][2].scene_type == "kitchen"
    assert float(np.mean(counts)) >= 40.0, counts
    per_role = Counter(d.role for *_, sim in out for d in sim.detections.detections)
    assert per_role[Role.U] > per_role[Role.C] > per_role[Role.O] > 0
    # every detection is a real node or a false positive, and most are real
    real = sum(n != 0 for *_, sim in out for n in sim.source_node)
    assert real >= 0.95 * sum(counts)
