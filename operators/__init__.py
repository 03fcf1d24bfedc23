"""Operator processes: each a short loop over its inputs (see docs/architecture.md)."""
