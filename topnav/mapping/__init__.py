"""Mapping: what the robot remembers of its teach runs (paper section 4.2).

``memory``: a visual memory of keyframes chosen from one run (Algorithm A2) with their
embeddings and cached local features. ``topomap``: the topological map of several memories,
an edge where visual similarity and the unicycle's geometric limits both allow (Algorithm
A3), and its folder on disk.

May import: perception, ``topnav.params``, ``topnav.files``. No Zenoh, no processes, nothing
from transport, viewers, tasks, the CLI, the benches or the simulator.
"""
