"""The online functional graph mapper (paper § Online Functional Graph Mapping; reference/mapper.md).

One module per concern: :mod:`~fslam.map.nodes` (node state and its readout under the latest poses),
:mod:`~fslam.map.association` (functional-context-constrained node association),
:mod:`~fslam.map.geometry` (the anchor-keyframe geometry life cycle), :mod:`~fslam.map.posterior` and
:mod:`~fslam.map.local_edges` (the temporal edge posterior and graph commitment),
:mod:`~fslam.map.remote` (remote relations), :mod:`~fslam.map.consolidation` (duplicates and purges),
:mod:`~fslam.map.graph` (the persistent edges and the O-C-U hierarchy), :mod:`~fslam.map.readout`
(snapshots, O-U collapse, keyframe signatures), the reference's optional :mod:`~fslam.map.cabinet`
(cabinet aggregation) and :mod:`~fslam.map.final_adjust` (final adjustments), both off by default, and
:mod:`~fslam.map.mapper` (the per-frame, per-keyframe and end-of-run schedule).
"""
