"""``python -m fslam`` runs the command line."""

from __future__ import annotations

from fslam.cli import main

main()
