"""Batched tensor filters used by the explorers."""
