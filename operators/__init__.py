"""Operator processes: each a short loop over its inputs (see DESIGN.md)."""
