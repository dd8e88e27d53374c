"""Baselines that train and evaluate through GeoViT's tasks (same loss, metrics, tiling)."""

from geovit.baselines.raft import RAFTBaseline

__all__ = ["RAFTBaseline"]
