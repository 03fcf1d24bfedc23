"""Viewers: what people look at.

``plots`` (floor plans, maps and runs as PNG), ``video`` (one frame per recorded step: the
camera with its inlier matches, a top-down panel, a caption) and ``foxglove_view`` (the
Foxglove topics, live, exported and played back).

May import: the algorithm packages, transport and the simulator (to draw ground truth).
Nothing from tasks, the CLI, the benches or the operators.
"""
