"""TALON's model: frozen DINOv3 backbone, spatiotemporal adapters, temporal heatmap decoder, DSNT, losses; the
checkpoint folder every reader and writer uses (`checkpoint`), and the precision it runs in (`precision`)."""

from talon.model.talon import TalonModel, TalonOutput, build_model

__all__ = ["TalonModel", "TalonOutput", "build_model"]
