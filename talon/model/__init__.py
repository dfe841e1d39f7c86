"""TALON's model: frozen DINOv3 backbone, spatiotemporal adapters, temporal heatmap decoder, DSNT, losses."""

from talon.model.talon import TalonModel, TalonOutput, build_model

__all__ = ["TalonModel", "TalonOutput", "build_model"]
