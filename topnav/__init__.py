"""topnav: visual teach-and-repeat navigation with a topological map, as a Zenoh dataflow."""

__version__ = "0.1.0"
