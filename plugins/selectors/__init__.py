"""Keyframe selectors: the paper's penalty-based source selection."""
