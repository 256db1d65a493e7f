"""Geometric backbones: the CPU RGB-D tracker and the ground-truth backbone with drift."""
