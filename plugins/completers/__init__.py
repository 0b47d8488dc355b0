"""Depth completers without learning (the learned one is in networks)."""
